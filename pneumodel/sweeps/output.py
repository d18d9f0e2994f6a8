"""The files of a sweep: one Parquet table (a row per run) and one netCDF file of resampled
trajectories (dims ``run`` x ``sample``).

pandas, pyarrow, xarray, h5netcdf and h5py are the optional ``[scale]`` extra, so they are
imported inside the functions: the rest of the package works without them. Both files are
written to a temporary name beside the target and then moved into place (as in
:mod:`pneumodel.io`), so a reader or a crash never sees a half-written file.
"""

from __future__ import annotations

import importlib
import os
import re
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..validation import InputError

if TYPE_CHECKING:
    import pandas
    import xarray

__all__ = ["require_scale", "write_table", "read_table", "read_metadata", "resample",
           "write_trajectories", "read_trajectories", "UNITS"]

_SCALE = ("pandas", "pyarrow", "xarray", "h5netcdf", "h5py")

#: Units of the trajectory signals (netCDF ``units`` attribute); "1" is dimensionless.
UNITS = {"t": "s", "x": "m", "x_d": "m", "v": "m/s", "p1": "Pa", "p2": "Pa", "p1_d": "Pa",
         "p2_d": "Pa", "u1": "kg/s", "u2": "kg/s", "f_l": "N", "mode1": "1", "mode2": "1"}

#: Column kinds of the row fields whose type cannot be read off their values when every
#: run has None there (e.g. ``failure`` when nothing failed): the schema of a sweep's table
#: then does not depend on which runs happened to fail.
_STRING_COLUMNS = frozenset({"gain_set", "controller", "scenario", "model_hash", "failure"})
_INT_COLUMN = re.compile(r"^(run|point|valve_excitations_v\d+|chamber\d+_excitations)$")


def require_scale() -> None:
    """Raise :class:`InputError` unless the ``[scale]`` extra can be imported.

    The message names the module that failed to import and the install command.
    """
    for name in _SCALE:
        try:
            importlib.import_module(name)
        except ImportError as exc:
            # exc.name is the module actually missing, which may be a dependency of `name`.
            missing = getattr(exc, "name", None) or name
            raise InputError("pneumodel sweep: the [scale] extra is missing (pip install "
                             f"'pneumodel[scale]'): no module named {missing}") from None


@contextmanager
def _atomic(path: Path) -> Iterator[Path]:
    """Yield a temporary name beside ``path``; move it to ``path`` if the block succeeds."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


_KINDS = (("none", type(None)), ("bool", bool | np.bool_), ("int", int | np.integer),
          ("float", float | np.floating), ("str", str))


def _column_type(name: str, values: list):
    """The pyarrow type of column ``name`` from its values (None = missing)."""
    import pyarrow as pa

    # First match wins: bool before int, since True is an int to isinstance.
    kinds = {next((k for k, types in _KINDS if isinstance(v, types)), "?") for v in values}
    kinds -= {"none"}
    if not kinds:
        kinds = {"str" if name in _STRING_COLUMNS else
                 "int" if _INT_COLUMN.match(name) else "float"}
    if kinds == {"int", "float"}:  # e.g. a varied input written as 1 in one row, 1.5 in another
        kinds = {"float"}
    if len(kinds) > 1 or "?" in kinds:
        found = sorted({type(v).__name__ for v in values if v is not None})
        raise InputError(f"sweep table column {name!r}: values of types {found}; need one of "
                         "int, float, bool or str per column")
    return {"bool": pa.bool_(), "int": pa.int64(), "float": pa.float64(),
            "str": pa.string()}[kinds.pop()]


def write_table(rows: list[dict], path: Path, columns: Sequence[str] | None = None,
                metadata: Mapping[str, str] | None = None) -> None:
    """Write ``rows`` (one dict per run) to a Parquet file at ``path``, atomically.

    Parameters
    ----------
    rows : one flat dict per run, in the order of the file's rows. Values are int, float,
        bool, str or None (missing: a null in the file).
    path : the ``.parquet`` file to write.
    columns : the column order; a row without one of these keys has a null there. A key
        outside ``columns`` is an error, so that no data is dropped silently. Default: the
        keys in order of first appearance.
    metadata : str -> str pairs stored in the Parquet schema's key-value metadata (model
        hashes, versions, the sweep file as JSON).

    Notes
    -----
    Integer columns are nullable ``Int64`` when read back (whether or not a run failed),
    float columns ``float64`` with NaN for None. Nothing time-dependent is written, so
    identical rows give a byte-identical file.
    """
    require_scale()
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    # Arrow types whose pandas default (float64 with NaN, object) would lose the type.
    nullable = {pa.int64(): pd.Int64Dtype(), pa.bool_(): pd.BooleanDtype()}
    keys = list(dict.fromkeys(k for row in rows for k in row))
    columns = keys if columns is None else list(columns)
    if len(set(columns)) != len(columns):
        raise InputError(f"sweep table {path}: duplicate names in columns {columns}")
    if extra := [k for k in keys if k not in columns]:
        raise InputError(f"sweep table {path}: row keys not in columns: {extra}")
    frame = {}
    for name in columns:
        values = [row.get(name) for row in rows]
        values = [v.item() if isinstance(v, np.generic) else v for v in values]
        array = pa.array(values, type=_column_type(name, values))
        frame[name] = array.to_pandas(types_mapper=nullable.get)
    # Through pandas, so that the file carries pandas' metadata and a plain pd.read_parquet
    # gives back the nullable Int64 columns too.
    table = pa.Table.from_pandas(pd.DataFrame(frame, columns=columns), preserve_index=False)
    metadata = dict(metadata or {})
    if any(not isinstance(k, str) or not isinstance(v, str) for k, v in metadata.items()):
        raise InputError(f"sweep table {path}: metadata keys and values must be str")
    if reserved := sorted({"pandas", "ARROW:schema"} & set(metadata)):
        raise InputError(f"sweep table {path}: metadata {reserved} is reserved by pandas/pyarrow")
    table = table.replace_schema_metadata(
        {**table.schema.metadata, **{k.encode(): v.encode() for k, v in metadata.items()}})
    with _atomic(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def read_table(path: Path) -> pandas.DataFrame:
    """The Parquet table written by :func:`write_table` (ints as nullable ``Int64``)."""
    require_scale()
    import pandas as pd

    return pd.read_parquet(Path(path), engine="pyarrow")


def read_metadata(path: Path) -> dict[str, str]:
    """The ``metadata`` given to :func:`write_table` (pandas' own entry left out)."""
    require_scale()
    import pyarrow.parquet as pq

    meta = pq.read_schema(Path(path)).metadata or {}
    return {k.decode(): v.decode() for k, v in meta.items()
            if k not in (b"pandas", b"ARROW:schema")}


#: Relative to the time span: how close a resampled time must be to a sample to be "at" it.
_HOLD_TOLERANCE = 1e-9


def resample(trajectory: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """``trajectory`` at ``n`` points evenly spaced on [t[0], t[-1]].

    Parameters
    ----------
    trajectory : equal-length 1-D arrays, among them the non-decreasing time ``t`` [s].
    n : number of points (>= 2).

    Returns
    -------
    dict
        ``t`` and every signal at the new times: linear interpolation (float64), except the
        valve modes (``mode*``), which hold the value of the last sample at or before the
        new time (a mode between two values does not exist; "at" up to rounding). The end
        points equal the original first and last samples.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 2:
        raise InputError(f"resample: n = {n!r}, need an integer >= 2")
    t = np.asarray(trajectory.get("t", []), dtype=float)
    if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise InputError("resample: the time 't' must be a non-empty, finite, non-decreasing "
                         f"1-D array (got shape {t.shape})")
    t_new = np.linspace(t[0], t[-1], int(n))
    # Index of the last original sample at or before each new time (the hold of a mode). A
    # new time within rounding of a sample (linspace gives 0.09999999999999999 for 0.1) is
    # at that sample, as it is for np.interp; otherwise the mode would lag one sample there.
    tol = _HOLD_TOLERANCE * (t[-1] - t[0])
    held = np.clip(np.searchsorted(t, t_new + tol, side="right") - 1, 0, t.size - 1)
    out = {"t": t_new}
    for name, values in trajectory.items():
        if name == "t":
            continue
        values = np.asarray(values)
        if values.shape != t.shape:
            raise InputError(f"resample: signal {name!r} has shape {values.shape}, "
                             f"'t' has {t.shape}")
        # Valve modes are discrete: held, never interpolated.
        out[name] = (values[held] if name.startswith("mode")
                     else np.interp(t_new, t, values.astype(float)))
    return out


def write_trajectories(trajectories: Sequence[tuple[int, dict[str, np.ndarray]]], path: Path,
                       n_samples: int = 2000, attrs: Mapping[str, str] | None = None) -> None:
    """Write the runs' trajectories, resampled to ``n_samples`` points, to one netCDF4 file.

    Parameters
    ----------
    trajectories : (run index, trajectory) pairs; every trajectory has the same signals
        (see :func:`resample`), its length may differ. Failed runs may be left out.
    path : the ``.nc`` file to write (engine h5netcdf), atomically.
    n_samples : points per run after :func:`resample`.
    attrs : str -> str global attributes of the file.

    Notes
    -----
    Dims ``("run", "sample")``; coordinates ``run`` (the run indices) and
    ``original_samples(run)`` (lengths before resampling); data variables ``t`` [s] and each
    signal, with ``units`` attributes from :data:`UNITS`.
    """
    require_scale()
    import xarray as xr

    runs = [int(run) for run, _ in trajectories]
    if len(set(runs)) != len(runs):
        raise InputError(f"sweep trajectories {path}: repeated run indices in {runs}")
    if any(not isinstance(k, str) or not isinstance(v, str) for k, v in (attrs or {}).items()):
        raise InputError(f"sweep trajectories {path}: attrs keys and values must be str")
    # Filled run by run: thousands of runs x 2000 samples x 11 signals are held once, not
    # also as a list of resampled copies.
    data: dict[str, np.ndarray] = {}
    lengths = np.zeros(len(runs), dtype=np.int64)
    for i, (run, trajectory) in enumerate(trajectories):
        tr, lengths[i] = resample(trajectory, n_samples), np.size(trajectory["t"])
        if i == 0:
            data = {k: np.empty((len(runs), n_samples), dtype=v.dtype) for k, v in tr.items()}
        if set(tr) != set(data):
            raise InputError(f"sweep trajectories {path}: run {run} has signals {sorted(tr)}, "
                             f"run {runs[0]} has {sorted(data)}")
        for name, values in tr.items():
            data[name][i] = values
    variables = {k: xr.Variable(("run", "sample"), v, attrs={"units": UNITS[k]} if k in UNITS
                                else {}) for k, v in data.items()}
    ds = xr.Dataset(variables, coords={"run": ("run", np.array(runs, dtype=np.int64)),
                                       "original_samples": ("run", lengths)},
                    attrs=dict(attrs or {}))
    # Neighbouring samples (and modes) barely change: compression shrinks the file severalfold.
    encoding = {name: {"zlib": True, "complevel": 4, "shuffle": True} for name in data}
    with _atomic(path) as tmp:
        ds.to_netcdf(tmp, engine="h5netcdf", encoding=encoding)


def read_trajectories(path: Path) -> xarray.Dataset:
    """The Dataset written by :func:`write_trajectories`, loaded into memory (file closed)."""
    require_scale()
    import xarray as xr

    with xr.open_dataset(Path(path), engine="h5netcdf") as ds:
        return ds.load()

