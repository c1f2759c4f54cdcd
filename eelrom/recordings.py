"""Trials recorded elsewhere, in and out: NPZ, HDF5 and CSV time series.

NPZ and HDF5 hold arrays ``inputs`` (m, K) in kPa, ``outputs`` (p, K) in mm, optionally
``states`` (n, K), and ``dt`` (s) or ``time`` (K,). A CSV has a header row, a time column
(s) and one column per input and output; the plan's entry names them. The samples must be
uniform at the plan's ``dt``; with ``nonuniform: resample`` they are interpolated linearly
onto ``t = 0, dt, 2 dt, ...`` instead. :func:`write_recording` writes the same formats, so an
exported trial imports back unchanged.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import RecordingError

FORMATS = {".npz": "npz", ".h5": "hdf5", ".hdf5": "hdf5", ".csv": "csv"}


def recording_format(path: str | Path) -> str:
    """``npz``, ``hdf5`` or ``csv`` from the file's suffix.

    Returns
    -------
    str

    Raises
    ------
    RecordingError
        For another suffix.
    """
    fmt = FORMATS.get(Path(path).suffix.lower())
    if fmt is None:
        raise RecordingError(f"{path}: a recording is .npz, .h5, .hdf5 or .csv, not '{Path(path).suffix}'")
    return fmt


def has_states(path: str | Path) -> bool:
    """Whether a recording holds states (a CSV never does).

    Returns
    -------
    bool
    """
    fmt = recording_format(path)
    if fmt == "csv":
        return False
    try:
        if fmt == "npz":
            with np.load(path, allow_pickle=False) as f:
                return "states" in f.files
        import h5py

        with h5py.File(path, "r") as f:
            return "states" in f
    except (OSError, ValueError) as exc:
        raise RecordingError(f"{path}: cannot be read as {fmt.upper()}: {exc}") from None


def read_recording(path: str | Path, dt: float, *, time: str = "time", inputs=None, outputs=None,
                   nonuniform: str = "refuse") -> dict[str, np.ndarray]:
    """A recorded trial, checked, on the uniform grid ``t_k = k dt``.

    Returns
    -------
    dict
        ``inputs`` (m, K), ``outputs`` (p, K), ``states`` (n, K) or None, ``time`` (K,) from 0.

    Raises
    ------
    RecordingError
        One sentence naming the file and what is wrong; nothing is written.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "run.npz"
    >>> np.savez(path, inputs=np.zeros((2, 5)), outputs=np.ones((4, 5)), dt=0.01)
    >>> read_recording(path, 0.01)["outputs"].shape
    (4, 5)
    """
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording")
    fmt = recording_format(path)
    data = _read_csv(path, time, inputs, outputs) if fmt == "csv" else _read_arrays(path, fmt)
    u, y, x, t = data["inputs"], data["outputs"], data.get("states"), data["time"]
    for name, a in (("inputs", u), ("outputs", y), ("states", x)):
        if a is None:
            continue
        if a.ndim != 2:
            raise RecordingError(f"{path}: {name} must be 2-D ({name[0]}, K), got shape {a.shape}")
        if a.shape[1] != len(t):
            raise RecordingError(f"{path}: {name} has {a.shape[1]} samples, the time axis {len(t)} "
                                 f"(arrays are (channels, K), time along the second axis)")
        bad = ~np.isfinite(a)
        if bad.any():
            i, k = map(int, np.argwhere(bad)[0])
            raise RecordingError(f"{path}: {name} has {int(bad.sum())} NaN or infinite values (first: row {i}, "
                                 f"sample {k})")
    if len(t) < 2:
        raise RecordingError(f"{path}: a trial needs at least 2 samples, got {len(t)}")
    steps = np.diff(t)
    if not (steps > 0).all():
        k = int(np.flatnonzero(steps <= 0)[0])
        raise RecordingError(f"{path}: time must increase, but t[{k + 1}] = {t[k + 1]:g} s follows t[{k}] = {t[k]:g} s")
    t = t - t[0]
    if np.abs(steps - dt).max() > 1e-6 * dt:
        if nonuniform != "resample":
            raise RecordingError(f"{path}: its time steps are {steps.min():g}..{steps.max():g} s, the plan's dt is "
                                 f"{dt:g} s; record at dt, change simulate.integrator.dt, or set nonuniform: resample")
        grid = np.arange(int(np.floor(t[-1] / dt + 1e-9)) + 1) * dt
        u, y = (_interp(a, t, grid) for a in (u, y))
        x = None if x is None else _interp(x, t, grid)
        t = grid
    else:
        t = np.arange(len(t)) * dt
    return {"inputs": u, "outputs": y, "states": x, "time": t}


def _interp(a: np.ndarray, t: np.ndarray, grid: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(grid, t, row) for row in a])


def _read_arrays(path: Path, fmt: str) -> dict:
    try:
        if fmt == "npz":
            with np.load(path, allow_pickle=False) as f:
                arrays = {k: np.asarray(f[k], float) for k in f.files}
        else:
            import h5py

            with h5py.File(path, "r") as f:
                arrays = {k: np.asarray(f[k][()], float) for k in f if isinstance(f[k], h5py.Dataset)}
    except (OSError, ValueError, TypeError) as exc:
        raise RecordingError(f"{path}: cannot be read as {fmt.upper()} arrays: {exc}") from None
    for name in ("inputs", "outputs"):
        if name not in arrays:
            raise RecordingError(f"{path}: has no array '{name}' (it has: {', '.join(sorted(arrays)) or 'none'})")
    k = arrays["outputs"].shape[-1] if arrays["outputs"].ndim else 0
    if "time" in arrays:
        t = arrays["time"].ravel()
    elif "dt" in arrays:
        dt = float(arrays["dt"].ravel()[0])
        if not dt > 0:
            raise RecordingError(f"{path}: dt must be a positive number of seconds, got {dt:g}")
        t = np.arange(k) * dt
    else:
        raise RecordingError(f"{path}: has neither 'dt' nor 'time'; give the sampling time")
    return {"inputs": arrays["inputs"], "outputs": arrays["outputs"], "states": arrays.get("states"), "time": t}


def _read_csv(path: Path, time: str, inputs, outputs) -> dict:
    if not inputs or not outputs:
        raise RecordingError(f"{path}: a CSV recording needs the plan entry's inputs and outputs (column names)")
    try:
        with open(path, newline="") as f:
            header = [h.strip() for h in f.readline().strip().split(",")]
        table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{path}: cannot be read as a CSV of numbers with a header row: {exc}") from None
    if table.shape[1] != len(header):
        raise RecordingError(f"{path}: the header names {len(header)} columns, the rows have {table.shape[1]}")
    missing = [c for c in [time, *inputs, *outputs] if c not in header]
    if missing:
        raise RecordingError(f"{path}: has no column {', '.join(map(repr, missing))} (it has: {', '.join(header)})")
    col = {h: i for i, h in enumerate(header)}
    return {"time": table[:, col[time]], "inputs": table[:, [col[c] for c in inputs]].T,
            "outputs": table[:, [col[c] for c in outputs]].T}


def write_recording(path: str | Path, inputs: np.ndarray, outputs: np.ndarray, dt: float,
                    states: np.ndarray | None = None, input_names=None, output_names=None,
                    reference: np.ndarray | None = None) -> Path:
    """Write a trial as NPZ, HDF5 or CSV (by the suffix); CSV drops the states.

    CSV columns are ``time``, ``u0``.. and ``y0``.. unless named, then ``r0``.. for a closed loop's
    ``reference`` (p, K); numbers are written with 17 significant digits, so :func:`read_recording`
    gets the same doubles back.

    Returns
    -------
    Path

    Examples
    --------
    >>> import tempfile, pathlib
    >>> path = write_recording(pathlib.Path(tempfile.mkdtemp()) / "run.csv", np.zeros((1, 3)), np.ones((2, 3)), 0.01)
    >>> path.read_text().splitlines()[0]
    'time,u0,y0,y1'
    """
    path = Path(path)
    fmt = recording_format(path)
    k = outputs.shape[1]
    if fmt == "csv":
        names = ["time", *(input_names or [f"u{i}" for i in range(len(inputs))]),
                 *(output_names or [f"y{i}" for i in range(len(outputs))])]
        columns = [np.arange(k) * dt, inputs.T, outputs.T]
        if reference is not None:
            names += [f"r{i}" for i in range(len(reference))]
            columns.append(reference.T)
        table = np.column_stack(columns)
        np.savetxt(path, table, delimiter=",", header=",".join(names), comments="", fmt="%.17g")
        return path
    arrays = {"inputs": inputs, "outputs": outputs, "dt": np.array(dt)}
    for name, a in (("states", states), ("reference", reference)):
        if a is not None:
            arrays[name] = a
    if fmt == "npz":
        np.savez(path, **arrays)
    else:
        import h5py

        with h5py.File(path, "w") as f:
            for name, a in arrays.items():
                f.create_dataset(name, data=a)
    return path
