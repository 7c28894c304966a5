/* The C interface's steering and error paths: set heading, reset, state between kinds, refused
 * samples and settings. Prints one line per failed check and exits 1 if any failed. */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "mpo_ahrs.h"

static int failures = 0;

static void check(int ok, const char *what) {
    if (!ok) {
        printf("FAILED: %s\n", what);
        failures++;
    }
}

static MpoAhrs ekf, eskf;
static MpoAhrsState state;

int main(void) {
    const double gyro[3] = {0.001, -0.002, 0.0005};
    const double accel[3] = {0.3, -0.2, -9.8};
    MpoAhrsSettings s;
    MpoAhrsOutput before, after;
    char name[32];

    check(mpo_ahrs_preset_name(0, name, sizeof name) > 0 && strcmp(name, "car") == 0, "first preset is car");
    check(mpo_ahrs_settings_default(&s, MPO_AHRS_ESKF, "nowhere") == MPO_AHRS_ERR_PRESET, "unknown preset refused");
    check(mpo_ahrs_settings_default(&s, 99, "car") == MPO_AHRS_ERR_KIND, "unknown kind refused");
    check(mpo_ahrs_settings_default(NULL, MPO_AHRS_ESKF, "car") == MPO_AHRS_ERR_NULL, "NULL refused");

    /* A setting out of range is named. */
    check(mpo_ahrs_settings_default(&s, MPO_AHRS_EKF, "car") == MPO_AHRS_OK, "defaults");
    check(s.kind == MPO_AHRS_EKF && s.of.ekf.aiding.gps_course_is_heading &&
              s.of.ekf.aiding.body_velocity == MPO_AHRS_BODY_VELOCITY_FORWARD,
          "the car preset: course is heading, forward velocity");
    check(mpo_ahrs_settings_noise(&s) == &s.of.ekf.noise && mpo_ahrs_settings_aiding(&s) == &s.of.ekf.aiding,
          "the parts every kind has");
    s.of.ekf.noise.gyro_noise = -1.0;
    check(mpo_ahrs_init(&ekf, &s) == MPO_AHRS_ERR_SETTINGS, "negative gyro_noise refused");
    check(strstr(mpo_ahrs_last_error(&ekf), "gyro_noise") != NULL, "the message names gyro_noise");
    check(mpo_ahrs_update_imu(&ekf, 0.0, gyro, accel) == MPO_AHRS_ERR_UNINITIALISED, "no updates after a failed init");

    /* An enumeration holding a value the core does not have is refused, not read. */
    check(mpo_ahrs_settings_default(&s, MPO_AHRS_EKF, "car") == MPO_AHRS_OK, "defaults");
    s.of.ekf.aiding.body_velocity = 7;
    check(mpo_ahrs_init(&ekf, &s) == MPO_AHRS_ERR_SETTINGS, "body_velocity 7 refused");
    check(strstr(mpo_ahrs_last_error(&ekf), "body_velocity") != NULL, "the message names body_velocity");

    /* Presets beyond the aiding: the hand-held error-state settings. */
    check(mpo_ahrs_settings_default(&s, MPO_AHRS_ESKF, "hand-held") == MPO_AHRS_OK, "hand-held ESKF");
    check(s.of.eskf.aiding.accel_soft == 4.0 && s.of.eskf.noise.gyro_noise == 0.002 &&
              s.of.eskf.disturbance.rest_gyro == 0.02,
          "the hand-held preset's accel_soft, gyro_noise and rest_gyro");
    s.kind = 99;
    check(mpo_ahrs_settings_aiding(&s) == NULL && mpo_ahrs_settings_noise(NULL) == NULL, "no parts of an unknown kind");
    check(mpo_ahrs_init(&ekf, &s) == MPO_AHRS_ERR_KIND, "unknown kind refused by init");

    check(mpo_ahrs_settings_default(&s, MPO_AHRS_EKF, "car") == MPO_AHRS_OK, "defaults");
    check(mpo_ahrs_init(&ekf, &s) == MPO_AHRS_OK, "EKF init");
    check(mpo_ahrs_settings_default(&s, MPO_AHRS_ESKF, "car") == MPO_AHRS_OK, "defaults");
    check(mpo_ahrs_init(&eskf, &s) == MPO_AHRS_OK, "ESKF init");

    MpoAhrs *both[2] = {&ekf, &eskf};
    for (int k = 0; k < 2; k++) {
        MpoAhrs *a = both[k];
        check(mpo_ahrs_set_heading(a, 1.0) == MPO_AHRS_ERR_NOT_STARTED, "no heading before the start");
        for (int i = 0; i < 200; i++) check(mpo_ahrs_update_imu_dt(a, 0.01, gyro, accel) == MPO_AHRS_OK, "update");
        const double bad[3] = {0.0, NAN, 0.0};
        check(mpo_ahrs_update_imu_dt(a, 0.01, bad, accel) == MPO_AHRS_ERR_INPUT, "NaN refused");
        check(strstr(mpo_ahrs_last_error(a), "not finite") != NULL, "the message says not finite");
        check(mpo_ahrs_update_imu(a, 1.0, gyro, accel) == MPO_AHRS_ERR_INPUT, "time going back refused");
        check(mpo_ahrs_update_imu(a, 2.005, gyro, accel) == MPO_AHRS_OK, "time 2.005 s after 200 steps of 0.01 s");
        mpo_ahrs_output(a, &before);
        check(mpo_ahrs_set_heading(a, 1.0) == MPO_AHRS_OK, "set heading");
        mpo_ahrs_output(a, &after);
        check(fabs(after.euler[2] - 1.0) < 1e-12, "yaw set");
        check(fabs(after.euler[0] - before.euler[0]) < 1e-12 && fabs(after.euler[1] - before.euler[1]) < 1e-12,
              "tilt kept");
        check(memcmp(after.gyro_bias, before.gyro_bias, sizeof after.gyro_bias) == 0, "bias kept");
        check(!(after.flags & MPO_AHRS_FLAG_HEADING_UNINITIALISED), "heading set");
        check(mpo_ahrs_set_heading(a, NAN) == MPO_AHRS_ERR_INPUT, "NaN heading refused");
    }

    /* A state goes only to an estimator of its own kind and settings. */
    check(mpo_ahrs_get_state(&ekf, &state) == MPO_AHRS_OK, "get state");
    check(mpo_ahrs_set_state(&eskf, &state) == MPO_AHRS_ERR_STATE, "an EKF state refused by the ESKF");
    MpoAhrsState junk;
    memset(&junk, 0x5a, sizeof junk);
    check(mpo_ahrs_set_state(&ekf, &junk) == MPO_AHRS_ERR_STATE, "not a state: refused");

    /* Reset: not started, and the clock starts again. */
    check(mpo_ahrs_reset(&ekf) == MPO_AHRS_OK, "reset");
    mpo_ahrs_output(&ekf, &after);
    check(after.flags & MPO_AHRS_FLAG_NOT_INITIALISED, "not started after reset");
    check(mpo_ahrs_update_imu(&ekf, 0.0, gyro, accel) == MPO_AHRS_OK, "time 0 accepted after reset");
    /* The state restores the clock too: time 0.0 is before the state's last sample. */
    check(mpo_ahrs_set_state(&ekf, &state) == MPO_AHRS_OK, "set state");
    check(mpo_ahrs_update_imu(&ekf, 0.5, gyro, accel) == MPO_AHRS_ERR_INPUT, "the state's clock restored");
    mpo_ahrs_output(&ekf, &after);
    check(fabs(after.euler[2] - 1.0) < 1e-12, "the state's heading restored");

    mpo_ahrs_state_release(&state);
    check(mpo_ahrs_set_state(&ekf, &state) == MPO_AHRS_ERR_STATE, "a released state is no longer one");
    mpo_ahrs_release(&ekf);
    mpo_ahrs_release(&eskf);
    check(mpo_ahrs_update_imu(&ekf, 9.0, gyro, accel) == MPO_AHRS_ERR_UNINITIALISED, "released");
    if (!failures) printf("all checks passed\n");
    return failures != 0;
}
