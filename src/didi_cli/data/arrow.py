"""Arrow columns as numpy rows, shared by the LeRobot (Parquet) and Minari (Arrow) readers.

pyarrow is imported inside the functions: the CLI starts, and every other format
imports, without it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from didi_cli.errors import DataError, UsageError


def require_pyarrow(what: str, extra: str) -> Any:
    """The pyarrow module, or a usage error that names the extra to install."""
    try:
        import pyarrow
    except ImportError:
        raise UsageError(
            f"reading {what} needs pyarrow, which is not installed",
            hint=f'pip install "didi-cli[{extra}]"',
        ) from None
    return pyarrow


def column_rows(column: Any, name: str, source: str) -> np.ndarray:
    """An Arrow column of numbers, or of (nested, fixed or variable) lists of numbers of
    one length per row, as an (N, D) array; one row per Arrow row.

    Raises a DataError naming ``name`` for nulls, ragged lists or values that are not
    numbers.
    """
    import pyarrow as pa
    import pyarrow.compute as pc

    array = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    rows = len(array)
    width = 1
    lists = (pa.types.is_list, pa.types.is_large_list, pa.types.is_fixed_size_list)
    while any(is_list(array.type) for is_list in lists):
        if array.null_count:
            raise DataError(
                f"{source}: '{name}' has {array.null_count} missing rows",
                hint="every step needs a value: drop or fill those rows",
            )
        lengths = np.asarray(pc.list_value_length(array).to_numpy(zero_copy_only=False))
        if lengths.size and (lengths != lengths[0]).any():
            raise DataError(
                f"{source}: '{name}' has rows of different lengths "
                f"({int(lengths.min())} to {int(lengths.max())})",
                hint="every step's vector needs the same length",
            )
        width *= int(lengths[0]) if lengths.size else 0
        array = array.flatten()
    numbers = (pa.types.is_integer, pa.types.is_floating, pa.types.is_boolean)
    if not any(is_number(array.type) for is_number in numbers):
        raise DataError(
            f"{source}: '{name}' holds {array.type} values, not numbers",
            hint="didi reads numeric vectors: leave this feature out",
        )
    if array.null_count:
        raise DataError(
            f"{source}: '{name}' has {array.null_count} missing values",
            hint="every step needs a value: drop or fill those rows",
        )
    values = np.asarray(array.to_numpy(zero_copy_only=False))
    if rows == 0:
        return values.reshape(0, max(width, 1))
    return values.reshape(rows, width)
