"""Delimited text tables of numbers, parsed by pyarrow's columnar CSV reader.

One parser for every CSV the project reads (its own log format and users' files read through a
mapping). pyarrow parses quoted fields and converts whole columns at once; it reports a bad row
without its line number, so on any parse error the file is scanned again with Python's ``csv``
module to name the first bad line and column exactly. Rows and file lines correspond one to one:
a quoted field may not span lines, and an empty line is an error, not skipped.

Empty cells are missing values (no sample of that stream on that row); ``nan``/``inf`` cells are
parsed as numbers, for the validators to report with their column.
"""

from __future__ import annotations

import csv
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from ..log import LogError

#: Bytes parsed at once: bounds the parser's memory whatever the file size.
BLOCK_BYTES = 1 << 22


@dataclass
class Block:
    """Consecutive data rows: file line of the first, values (NaN where empty) and fill masks."""

    first_line: int
    values: dict[str, np.ndarray]  # (n,) float64 per column read
    filled: dict[str, np.ndarray]  # (n,) bool: the cell was not empty

    def __len__(self) -> int:
        return len(next(iter(self.values.values()))) if self.values else 0


def sample_rows(
    filled: dict[str, np.ndarray], names: list[str], line: np.ndarray, path: str | Path, kind: str
) -> np.ndarray:
    """Indices of the rows where the stream ``kind`` (columns ``names``) has a sample: all its
    cells filled. A row with only some filled is an error naming its line and first empty column."""
    mask = np.column_stack([filled[n] for n in names])
    full = mask.all(axis=1)
    partial = np.flatnonzero(mask.any(axis=1) & ~full)
    if len(partial):
        r = int(partial[0])
        missing = [n for n, ok in zip(names, mask[r]) if not ok]
        raise LogError(
            f"{path} line {line[r]}, column {missing[0]!r}: stream {kind!r} is incomplete "
            f"(empty: {', '.join(missing)}); fill every column of a stream's sample or none"
        )
    return np.flatnonzero(full)


def header_fields(line: str, delimiter: str) -> list[str]:
    """A header line split into field names (quotes honoured, spaces around names stripped)."""
    return [name.strip() for name in next(csv.reader([line], delimiter=delimiter))]


def iter_blocks(
    path: str | Path,
    offset: int,
    first_line: int,
    names: Sequence[str],
    columns: Sequence[str],
    *,
    delimiter: str = ",",
) -> Iterator[Block]:
    """Parse the file from byte ``offset`` (file line ``first_line``) as rows of the fields
    ``names``; yield the ``columns`` among them as float blocks. Raises ``LogError`` naming the
    file, line and column of the first bad cell or row."""
    import pyarrow as pa
    import pyarrow.csv as pc

    # pyarrow's own file reader: its buffers stay outside Python's heap and bounded by the block.
    f = pa.OSFile(str(path))
    f.seek(offset)
    try:
        reader = pc.open_csv(
            f,
            read_options=pc.ReadOptions(column_names=list(names), block_size=BLOCK_BYTES),
            parse_options=pc.ParseOptions(delimiter=delimiter, ignore_empty_lines=False),
            convert_options=pc.ConvertOptions(
                column_types={c: pa.float64() for c in columns},
                include_columns=list(columns),
                null_values=[""],
                strings_can_be_null=True,
                quoted_strings_can_be_null=False,
            ),
        )
        line = first_line
        for batch in reader:
            values, filled = {}, {}
            for c in columns:
                col = batch.column(c)
                filled[c] = ~np.asarray(col.is_null(), dtype=bool)
                values[c] = col.to_numpy(zero_copy_only=False).astype(np.float64, copy=False)
            yield Block(line, values, filled)
            line += batch.num_rows
    except pa.ArrowInvalid as err:
        if "Empty CSV file" in str(err):
            return
        with open(path, "rb") as raw:
            raw.seek(offset)
            raise _locate(raw, path, first_line, names, columns, delimiter, err) from None
    finally:
        f.close()


def _locate(
    f: BinaryIO,
    path: str | Path,
    first_line: int,
    names: Sequence[str],
    columns: Sequence[str],
    delimiter: str,
    err: Exception,
) -> LogError:
    """The first bad row or cell after a pyarrow parse error, found by a slow exact scan."""
    import io

    wanted = [(names.index(c), c) for c in columns]
    text = io.TextIOWrapper(f, encoding="utf-8", newline="")
    rows = csv.reader(text, delimiter=delimiter, strict=True)
    read = 0  # physical lines read so far
    try:
        for row in rows:
            line = first_line + read
            where = f"{path} line {line}"
            if rows.line_num - read > 1:
                return LogError(f"{where}: a quoted field spans lines (not allowed in a log)")
            read = rows.line_num
            if not row:
                return LogError(f"{where}: the line is empty (remove empty lines)")
            if row[0].lstrip().startswith("#"):
                return LogError(f"{where}: comment lines are only allowed before the header")
            if len(row) != len(names):
                return LogError(
                    f"{where}: {len(row)} fields, expected {len(names)} (one per header column; "
                    f"leave the cells of a stream without a sample empty; a field holding the "
                    f"delimiter {delimiter!r} must be quoted)"
                )
            for i, name in wanted:
                cell = row[i]
                if cell == "":
                    continue
                try:
                    float(cell)
                except ValueError:
                    return LogError(
                        f"{where}, column {name!r}: cannot read {cell!r} as a number"
                    )
    except csv.Error as bad:
        return LogError(f"{path} line {first_line + rows.line_num - 1}: {bad}")
    except UnicodeDecodeError as bad:
        return LogError(f"{path}: not a UTF-8 text file ({bad})")
    return LogError(f"{path}: cannot parse the rows after line {first_line - 1}: {err}")
