/* Replays a recorded log through the mpo-ahrs C interface (C99).
 *
 *   replay KIND PRESET DECLINATION_RAD IN.csv OUT.csv [STATE_AT]
 *
 * KIND is ekf or eskf (mpo and esmpo too with the library built with std), PRESET a vehicle
 * preset (car, aircraft, unknown, ...). IN.csv holds one
 * event per line, in time order:
 *   imu,t,gx,gy,gz,ax,ay,az     (s, rad/s, m/s^2)
 *   mag,t,mx,my,mz              (uT)
 *   gps,t,lat,lon,alt,vn,ve,vd  (deg, deg, m, m/s)
 *   out                         (write the current estimate as a row of OUT.csv)
 * OUT.csv gets q0,q1,q2,q3,roll,pitch,yaw,bx,by,bz,sroll,spitch,syaw,flags per "out" line.
 *
 * With STATE_AT, the state after output row STATE_AT is copied into a second estimator, which
 * from then on is fed the same samples: its output must equal the first one's bit for bit.
 *
 * Compiled with -DMPO_AHRS_F32 it runs the single-precision library (built with the feature f32).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "mpo_ahrs.h"

static int fail(const char *what, const MpoAhrs *ahrs, int status) {
    fprintf(stderr, "replay: %s failed (%d): %s\n", what, status, ahrs ? mpo_ahrs_last_error(ahrs) : "");
    return 1;
}

/* Both estimators, the second one live once the state has been copied into it. */
static MpoAhrs ahrs, twin;

int main(int argc, char **argv) {
    if (argc < 6) {
        fprintf(stderr, "usage: replay KIND PRESET DECLINATION_RAD IN.csv OUT.csv [STATE_AT]\n");
        return 2;
    }
    if (mpo_ahrs_real_size() != sizeof(MpoAhrsReal)) {
        fprintf(stderr, "replay: the library's reals have %u bytes, this program's %u: define MPO_AHRS_F32 exactly for the f32 library\n",
                (unsigned)mpo_ahrs_real_size(), (unsigned)sizeof(MpoAhrsReal));
        return 2;
    }
    static const char *const kinds[] = {"ekf", "eskf", "mpo", "esmpo"};
    uint32_t kind = 0;
    while (kind < 4 && strcmp(argv[1], kinds[kind]) != 0) kind++;
    long state_at = argc > 6 ? atol(argv[6]) : -1;

    MpoAhrsSettings settings;
    int st = mpo_ahrs_settings_default(&settings, kind, argv[2]);
    if (st == MPO_AHRS_ERR_KIND) {
        fprintf(stderr, "replay: estimator %s is not in this build of the library\n", argv[1]);
        return 2;
    }
    if (st != MPO_AHRS_OK) {
        fprintf(stderr, "replay: unknown preset %s (%d)\n", argv[2], st);
        return 2;
    }
    /* Every setting of the kind is in settings.of; the aiding and noise parts every kind has. */
    mpo_ahrs_settings_aiding(&settings)->declination = (MpoAhrsReal)strtod(argv[3], NULL);
    if ((st = mpo_ahrs_init(&ahrs, &settings)) != MPO_AHRS_OK) return fail("init", &ahrs, st);

    FILE *in = fopen(argv[4], "r"), *out = fopen(argv[5], "w");
    if (!in || !out) {
        fprintf(stderr, "replay: cannot open %s or %s\n", argv[4], argv[5]);
        return 2;
    }
    char line[512];
    long line_no = 0, rows = 0, compared = 0, differ = 0;
    int twin_live = 0;
    /* An EKF's or ESKF's state is a plain struct (it could as well go to flash and back); an
     * MPO's holds its gain design on the heap until mpo_ahrs_state_release. */
    static MpoAhrsState saved;
    while (fgets(line, sizeof line, in)) {
        line_no++;
        double d[7] = {0};
        char tag[4] = {0};
        int n = sscanf(line, "%3[a-z],%lf,%lf,%lf,%lf,%lf,%lf,%lf", tag, &d[0], &d[1], &d[2], &d[3], &d[4], &d[5], &d[6]);
        MpoAhrsReal v[7];
        for (int k = 0; k < 7; k++) v[k] = (MpoAhrsReal)d[k];
        if (n >= 1 && strcmp(tag, "out") == 0) {
            MpoAhrsOutput o;
            if ((st = mpo_ahrs_output(&ahrs, &o)) != MPO_AHRS_OK) return fail("output", &ahrs, st);
            fprintf(out, "%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%u\n",
                    o.quat[0], o.quat[1], o.quat[2], o.quat[3], o.euler[0], o.euler[1], o.euler[2],
                    o.gyro_bias[0], o.gyro_bias[1], o.gyro_bias[2], o.sigma[0], o.sigma[1], o.sigma[2], o.flags);
            if (twin_live) {
                MpoAhrsOutput p;
                mpo_ahrs_output(&twin, &p);
                compared++;
                differ += memcmp(&o, &p, offsetof(MpoAhrsOutput, flags) + sizeof o.flags) != 0;
            }
            if (rows++ == state_at) {
                if ((st = mpo_ahrs_get_state(&ahrs, &saved)) != MPO_AHRS_OK) return fail("get_state", &ahrs, st);
                if ((st = mpo_ahrs_init(&twin, &settings)) != MPO_AHRS_OK) return fail("init", &twin, st);
                if ((st = mpo_ahrs_set_state(&twin, &saved)) != MPO_AHRS_OK) return fail("set_state", &twin, st);
                twin_live = 1;
            }
            continue;
        }
        MpoAhrs *targets[2] = {&ahrs, twin_live ? &twin : NULL};
        for (int k = 0; k < 2 && targets[k]; k++) {
            if (n == 8 && strcmp(tag, "imu") == 0) st = mpo_ahrs_update_imu(targets[k], v[0], &v[1], &v[4]);
            else if (n == 5 && strcmp(tag, "mag") == 0) st = mpo_ahrs_update_mag(targets[k], v[0], &v[1]);
            else if (n == 8 && strcmp(tag, "gps") == 0) st = mpo_ahrs_update_gps(targets[k], v[0], &v[1], &v[4]);
            else {
                fprintf(stderr, "replay: %s line %ld: not an event: %s", argv[4], line_no, line);
                return 2;
            }
            if (st != MPO_AHRS_OK) {
                fprintf(stderr, "replay: %s line %ld: ", argv[4], line_no);
                return fail("update", targets[k], st);
            }
        }
    }
    fclose(in);
    fclose(out);
    mpo_ahrs_release(&ahrs);
    mpo_ahrs_release(&twin);
    mpo_ahrs_state_release(&saved);
    if (state_at >= 0) {
        printf("state round trip: %ld rows compared, %ld differ\n", compared, differ);
        if (compared == 0 || differ) return 1;
    }
    printf("%ld rows\n", rows);
    return 0;
}
