"""Signals from MATLAB MAT-files: v5 (``scipy.io.loadmat``) and v7.3 (HDF5, ``h5py``).

A recorded measurement names each of its signals (``t``, ``u``, ``y``, ...) by a string;
:func:`read_mat_signals` resolves those strings in a MAT-file, in this order:

1. **A variable path**, MATLAB style: ``u``, ``log.time``, ``sim.signals(2).values``,
   ``ScopeData(:,2)`` (a column: Scope/To Workspace *Array*, time in column 1) or
   ``ans(2,:)`` (a row: To File, time in row 1). Indices are 1-based.
2. **A dSPACE ControlDesk signal**: in a struct with ``X`` (time rasters, ``X(k).Data``)
   and ``Y`` (signals with ``Name``, ``Data``, ``Unit``, ``Raster`` or ``XIndex``), the
   ``Y`` whose ``Name`` is the string, or the only one whose name ends with it (braces
   ignored: ``y_meas`` finds ``Model Root/laser/{y_meas}``).
3. **A Simulink "Structure with time" signal** by its ``label``
   (``var.signals(k).label``), unique across the file.

A signal that comes out of a Structure with time or a dSPACE record carries that time;
when the time column ``t`` names nothing in the file, the signals' own (common) time is
used. ``Simulink.SimulationData.Dataset``, ``timeseries`` and other MATLAB objects are
opaque outside MATLAB and are refused, with the save format to use instead.

Nothing is read before the file's size and its variables' claimed sizes are checked
against a byte budget (:func:`check_v5_sizes`, and the datasets' shapes for v7.3), so a
file whose header claims an absurd size is refused without reading it.
"""

from __future__ import annotations

import re
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

#: the text header and version field every MAT-file (v5 to v7.3) starts with
MAT_HEADER_BYTES = 128
#: the v5 element type of a zlib-compressed variable
MI_COMPRESSED = 15
#: numeric MATLAB classes a v7.3 dataset may have
_NUMERIC_CLASSES = {
    "double",
    "single",
    "int8",
    "uint8",
    "int16",
    "uint16",
    "int32",
    "uint32",
    "int64",
    "uint64",
    "logical",
}
#: what to save instead of an opaque object (one line, in every refusal)
SAVE_AS = (
    'save the signals as "Structure with time" (or "Array") in the To Workspace, '
    "To File or Scope block, or convert them in MATLAB before saving"
)
_PATH = re.compile(
    r"^[A-Za-z]\w*(\(\d+\)|\(:,\d+\)|\(\d+,:\))?"
    r"(\.[A-Za-z]\w*(\(\d+\)|\(:,\d+\)|\(\d+,:\))?)*$"
)
_SEGMENT = re.compile(r"([A-Za-z]\w*)(?:\((\d+)\)|\(:,(\d+)\)|\((\d+),:\))?")


class LogError(ValueError):
    """A problem with a recorded log, before it is given its spec key.

    Parameters
    ----------
    message : str
        What is wrong (one line, without the file's name).
    column : str, optional
        The measurement's column (``t``, ``u``, ``y``, ...) it concerns.
    """

    def __init__(self, message: str, column: str | None = None):
        super().__init__(message)
        self.message, self.column = message, column


@dataclass
class _Signal:
    """A resolved name: its values, the time it came with (or None) and its stated unit."""

    values: np.ndarray
    time: np.ndarray | None
    unit: str | None


def mat_version(head: bytes) -> int | None:
    """5 for a MAT-file v5/v7, 73 for v7.3 (HDF5 inside), None for anything else.

    Parameters
    ----------
    head : bytes
        At least the file's first 128 bytes.
    """
    if len(head) < MAT_HEADER_BYTES or not head.startswith(b"MATLAB"):
        return None
    order = head[126:128]
    if order not in (b"IM", b"MI"):
        return None
    version = struct.unpack("<H" if order == b"IM" else ">H", head[124:126])[0]
    return {0x0100: 5, 0x0200: 73}.get(version)


def check_v5_sizes(path: Path, budget: int) -> None:
    """Refuse a v5 MAT-file whose variables claim more bytes than the file holds, or that
    decompress to more than ``budget`` bytes, reading only element tags and streaming
    compressed data (nothing is kept).

    Raises
    ------
    LogError
        Naming the byte offset and the claimed size.
    """
    size = path.stat().st_size
    with path.open("rb") as fh:
        head = fh.read(MAT_HEADER_BYTES)
        endian = "<" if head[126:128] == b"IM" else ">"
        pos, total = MAT_HEADER_BYTES, 0
        while pos + 8 <= size:
            fh.seek(pos)
            mtype, nbytes = struct.unpack(endian + "II", fh.read(8))
            if mtype >> 16:  # a small data element: its data sits in the tag itself
                pos += 8
                continue
            if nbytes > size - pos - 8:
                raise LogError(
                    f"the variable at byte {pos} claims {nbytes} bytes, the file "
                    f"has {size - pos - 8} after it (truncated, or not a MAT-file)"
                )
            if mtype == MI_COMPRESSED:
                total += _inflated_size(fh, nbytes, budget - total, pos)
            else:
                total += nbytes
            if total > budget:
                raise LogError(
                    f"the variables hold more than {budget} bytes, beyond what a "
                    f"log of this run can need"
                )
            pos += 8 + nbytes + (0 if mtype == MI_COMPRESSED else (-nbytes) % 8)


def _inflated_size(fh, nbytes: int, room: int, pos: int) -> int:
    """The size a compressed element inflates to, stopping as soon as it exceeds ``room``."""
    d = zlib.decompressobj()
    left, out = nbytes, 0
    try:
        while left > 0:
            chunk = fh.read(min(left, 1 << 20))
            if not chunk:
                break
            left -= len(chunk)
            data = d.decompress(chunk, max(room - out, 0) + 1)
            out += len(data)
            while d.unconsumed_tail and out <= room:
                data = d.decompress(d.unconsumed_tail, max(room - out, 0) + 1)
                out += len(data)
            if out > room:
                raise LogError(
                    f"the compressed variable at byte {pos} inflates to more than "
                    f"{room} bytes, beyond what a log of this run can need"
                )
    except zlib.error as exc:
        raise LogError(f"the compressed variable at byte {pos} is corrupt ({exc})") from None
    return out


def read_mat_signals(
    path: Path, columns: dict[str, str], budget: int, units: dict[str, str] | None = None
) -> tuple[dict[str, np.ndarray], str]:
    """The signals ``columns`` names (see the module docstring) as float64 vectors.

    Parameters
    ----------
    path : pathlib.Path
        A MAT-file (v5/v7 or v7.3).
    columns : dict
        Measurement column (``t``, ``u``, ``y``, ...) -> the name to resolve.
    budget : int
        Bytes the file's variables may hold at most.
    units : dict, optional
        Column -> the unit it must have where the file states one (dSPACE ``Unit``).

    Returns
    -------
    signals : dict
        Column -> 1-D float64 array (``t`` included).
    source : str
        ``mat`` (v5) or ``mat-v7.3``.

    Raises
    ------
    LogError
        A missing or unusable signal, an opaque object, an absurd claimed size.
    """
    with path.open("rb") as fh:
        version = mat_version(fh.read(MAT_HEADER_BYTES))
    if version == 5:
        check_v5_sizes(path, budget)
        tree = _load_v5(path)
        source = "mat"
    elif version == 73:
        tree = _load_v73(path, budget)
        source = "mat-v7.3"
    else:
        raise LogError("not a MAT-file of version 5, 7 or 7.3")
    found: dict[str, _Signal] = {}
    missing_t = None
    for col, name in columns.items():
        try:
            found[col] = _resolve(tree, name, col)
        except _Missing as exc:
            if col != "t":
                raise LogError(exc.message, col) from None
            missing_t = exc.message
    times = {col: s.time for col, s in found.items() if s.time is not None}
    if "t" not in found:
        others = [c for c in found if c != "t"]
        if missing_t is None or not others or len(times) < len(others):
            raise LogError(missing_t or "no time", "t")
        first = others[0]
        for col in others[1:]:
            if times[col].shape != times[first].shape or not np.array_equal(
                times[col], times[first]
            ):
                raise LogError(
                    f"{columns[col]!r} and {columns[first]!r} come with different "
                    f"time vectors; name the time column t",
                    "t",
                )
        found["t"] = _Signal(times[first], None, "s")
    units = units or {}
    return {
        col: _numeric(found[col], columns.get(col, "time"), col, units.get(col)) for col in found
    }, source


class _Missing(LogError):
    """A name that resolves to nothing in the file (the time may still come from the
    signals)."""


# ---------------------------------------------------------------------------- v5
def _load_v5(path: Path) -> dict[str, Any]:
    import scipy.io

    try:
        tree = scipy.io.loadmat(str(path), simplify_cells=True, chars_as_strings=True)
    except (ValueError, TypeError, OSError, NotImplementedError, struct.error) as exc:
        raise LogError(f"cannot read the MAT-file ({exc})") from None
    return {k: v for k, v in tree.items() if k not in ("__header__", "__version__", "__globals__")}


# ---------------------------------------------------------------------------- v7.3
def _load_v73(path: Path, budget: int) -> dict[str, Any]:
    """The v7.3 file as the nested dicts, lists and arrays :func:`_load_v5` gives."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            claimed = 0

            def add(_name, obj):
                nonlocal claimed
                if isinstance(obj, h5py.Dataset):
                    claimed += int(obj.size) * obj.dtype.itemsize

            f.visititems(add)
            if claimed > budget:
                raise LogError(
                    f"the datasets claim {claimed} bytes, beyond what a log of "
                    f"this run can need ({budget} bytes)"
                )
            return {k: _h5_node(f, f[k]) for k in f if not k.startswith("#")}
    except OSError as exc:
        raise LogError(f"cannot read the MAT-file v7.3 ({exc})") from None


@dataclass
class _Opaque:
    """A MATLAB object (class ``cls``) that only MATLAB can read."""

    name: str
    cls: str


def _h5_node(f, obj) -> Any:
    import h5py

    cls = obj.attrs.get("MATLAB_class", b"")
    cls = cls.decode("ascii", "replace") if isinstance(cls, bytes) else str(cls)
    if isinstance(obj, h5py.Group):
        if cls and cls != "struct":
            return _Opaque(obj.name.lstrip("/"), cls)
        fields = {k: obj[k] for k in obj if not k.startswith("#")}
        refs = [isinstance(v, h5py.Dataset) and v.dtype == h5py.ref_dtype for v in fields.values()]
        if fields and all(refs):  # a struct array: each field a column of references
            n = max(v.size for v in fields.values())
            items = [
                {k: _h5_node(f, f[v[()].reshape(-1)[i]]) for k, v in fields.items()}
                for i in range(n)
            ]
            return items[0] if n == 1 else items
        return {k: _h5_node(f, v) for k, v in fields.items()}
    if cls and cls not in _NUMERIC_CLASSES and cls not in ("char", "cell", "struct"):
        return _Opaque(obj.name.lstrip("/"), cls)
    if "MATLAB_empty" in obj.attrs and obj.attrs["MATLAB_empty"]:
        return "" if cls == "char" else np.zeros(0)
    data = obj[()]
    if obj.dtype == h5py.ref_dtype:  # a cell array
        items = [_h5_node(f, f[r]) for r in data.T.reshape(-1)]
        return items[0] if len(items) == 1 else items
    if cls == "char":
        return "".join(map(chr, np.asarray(data).T.reshape(-1)))
    arr = np.asarray(data).T  # MATLAB writes column-major: h5py sees the dims reversed
    return np.squeeze(arr)


# ---------------------------------------------------------------------------- names
def _opaque_info(value: Any) -> tuple[str, str] | None:
    """``(name, class)`` of a MATLAB object, or None for data."""
    from scipy.io.matlab import MatlabFunction, MatlabObject, MatlabOpaque

    if isinstance(value, _Opaque):
        return value.name, value.cls
    if isinstance(value, MatlabOpaque):
        rec = value.reshape(-1)[0]
        return (
            rec["s0"].decode("latin1", "replace")
            if isinstance(rec["s0"], bytes)
            else str(rec["s0"]),
            rec["s2"].decode("latin1", "replace")
            if isinstance(rec["s2"], bytes)
            else str(rec["s2"]),
        )
    if isinstance(value, MatlabObject):
        return "", str(getattr(value, "classname", "object"))
    if isinstance(value, MatlabFunction):
        return "", "function_handle"
    return None


def _refuse_opaque(name: str, cls: str, col: str):
    what = f"{name!r} is " if name else "it is "
    raise LogError(
        f"{what}a MATLAB {cls} object, which cannot be read outside MATLAB; {SAVE_AS}", col
    )


def _resolve(tree: dict[str, Any], name: str, col: str) -> _Signal:
    """The signal ``name`` means in ``tree`` (the module docstring's three rules)."""
    head = name.split(".")[0].split("(")[0]
    if _PATH.match(name) and head in tree:
        return _walk(tree, name, col)
    for value in tree.values():  # an opaque object saved under this name
        info = _opaque_info(value)
        if info is not None and info[0] == name:
            _refuse_opaque(*info, col)
    hit = _dspace_lookup(tree, name, col)
    if hit is None:
        hit = _label_lookup(tree, name, col)
    if hit is not None:
        return hit
    names = [k for k in tree if k != "__function_workspace__"]
    opaque = [_opaque_info(v) for v in tree.values()]
    opaque = [i for i in opaque if i is not None]
    if opaque or "__function_workspace__" in tree:
        classes = sorted({c for _, c in opaque}) or ["MATLAB"]
        raise _Missing(
            f"no variable or signal {name!r}; the file holds "
            f"{', '.join(classes)} objects, which cannot be read outside "
            f"MATLAB; {SAVE_AS}",
            col,
        )
    raise _Missing(
        f"no variable or signal {name!r} (the file has: {', '.join(names[:12]) or 'nothing'})", col
    )


def _walk(tree: dict[str, Any], name: str, col: str) -> _Signal:
    node: Any = tree
    time = None
    where = ""
    for seg in name.split("."):
        field, index, column, row = _SEGMENT.fullmatch(seg).groups()
        if isinstance(node, dict) and _is_timed(node) and field not in node:
            node = _label_in(node, field, name, col)  # var.label
            where = f"{where}.{field}"
            continue
        if not isinstance(node, dict) or field not in node:
            have = ", ".join(node) if isinstance(node, dict) else type(node).__name__
            raise _Missing(f"no {field!r} in {where or 'the file'} (it has: {have})", col)
        node = node[field]
        where = f"{where}.{field}" if where else field
        info = _opaque_info(node)
        if info is not None:
            _refuse_opaque(info[0] or where, info[1], col)
        if isinstance(node, dict) and _is_timed(node):
            time = _as_array(node.get("time"))
        if index is not None:
            node = _item(node, int(index), where, col)
            where = f"{where}({index})"
        elif column is not None or row is not None:
            node = _slice(node, column, row, where, col)
            where = f"{where}{seg[len(field) :]}"
    if isinstance(node, dict) and _is_timed(node):
        sig = node["signals"]
        sigs = sig if isinstance(sig, list) else [sig]
        if len(sigs) == 1 and np.asarray(sigs[0].get("values")).ndim <= 1:
            return _Signal(_as_array(sigs[0]["values"]), _as_array(node.get("time")), None)
        raise LogError(
            f"{name!r} is a Structure with time of {len(sigs)} signal(s) or "
            f"several columns; name one: {name}.signals(k).values or its label",
            col,
        )
    if isinstance(node, dict) and "Data" in node and "Name" in node:  # a dSPACE signal
        return _Signal(_as_array(node["Data"]), None, _text(node.get("Unit")))
    return _Signal(node, time, None)


def _is_timed(node: dict) -> bool:
    return "time" in node and "signals" in node


def _label_in(node: dict, label: str, name: str, col: str):
    sigs = node["signals"] if isinstance(node["signals"], list) else [node["signals"]]
    hits = [s for s in sigs if isinstance(s, dict) and _text(s.get("label")) == label]
    if len(hits) != 1:
        raise _Missing(f"{name!r}: {len(hits)} signals labelled {label!r}", col)
    return hits[0]["values"]


def _item(node: Any, index: int, where: str, col: str) -> Any:
    items = node if isinstance(node, list) else [node]
    if not 1 <= index <= len(items):
        raise LogError(f"{where}({index}): index beyond its {len(items)} element(s)", col)
    return items[index - 1]


def _slice(node: Any, column: str | None, row: str | None, where: str, col: str):
    arr = np.asarray(node)
    if arr.dtype.kind not in "fiub" or arr.ndim != 2:
        raise LogError(
            f"{where!r} is not a numeric matrix (shape {arr.shape}); cannot take "
            f"a {'column' if column else 'row'} of it",
            col,
        )
    k = int(column or row)
    n = arr.shape[1] if column is not None else arr.shape[0]
    if not 1 <= k <= n:
        raise LogError(
            f"{where!r} has {n} {'columns' if column else 'rows'}, asked for number {k}", col
        )
    return arr[:, k - 1] if column is not None else arr[k - 1, :]


def _text(value: Any) -> str | None:
    if isinstance(value, str):
        return value
    if isinstance(value, np.ndarray) and value.dtype.kind == "U":
        return "".join(value.reshape(-1).tolist())
    return None


def _as_array(value: Any) -> np.ndarray:
    return np.asarray(value) if value is not None else np.zeros(0)


def _dspace_records(tree: dict[str, Any]) -> list[dict]:
    return [v for v in tree.values() if isinstance(v, dict) and "X" in v and "Y" in v]


def _dspace_lookup(tree: dict[str, Any], name: str, col: str) -> _Signal | None:
    """A ControlDesk signal by its full name, or by a unique suffix (braces ignored)."""
    wanted = name.replace("{", "").replace("}", "")
    exact, suffix = [], []
    for rec in _dspace_records(tree):
        ys = rec["Y"] if isinstance(rec["Y"], list) else [rec["Y"]]
        for y in ys:
            full = _text(y.get("Name")) or ""
            bare = full.replace("{", "").replace("}", "")
            if full == name:
                exact.append((rec, y))
            elif (
                bare == wanted
                or bare.endswith("/" + wanted)
                or ("/" not in wanted and bare.split("/")[-1] == wanted)
            ):
                suffix.append((rec, y))
    hits = exact or suffix
    if not hits:
        return None
    if len(hits) > 1:
        names = ", ".join(repr(_text(y.get("Name"))) for _, y in hits[:6])
        raise LogError(
            f"{name!r} matches {len(hits)} dSPACE signals ({names}); give more of the name", col
        )
    rec, y = hits[0]
    return _Signal(
        _as_array(y.get("Data")), _dspace_time(rec, y, name, col), _text(y.get("Unit")) or None
    )


def _dspace_time(rec: dict, y: dict, name: str, col: str) -> np.ndarray:
    """The time raster of a ControlDesk signal: ``XIndex`` (1-based) or the ``X`` of the
    same ``Raster``, or the only ``X``."""
    xs = rec["X"] if isinstance(rec["X"], list) else [rec["X"]]
    if "XIndex" in y and np.size(y["XIndex"]) == 1:
        k = int(np.asarray(y["XIndex"]).reshape(-1)[0])
        if 1 <= k <= len(xs):
            return _as_array(xs[k - 1].get("Data"))
    raster = _text(y.get("Raster"))
    same = [x for x in xs if raster is not None and _text(x.get("Raster")) == raster]
    if len(same) == 1:
        return _as_array(same[0].get("Data"))
    if len(xs) == 1:
        return _as_array(xs[0].get("Data"))
    raise LogError(
        f"{name!r}: cannot tell which of the {len(xs)} time rasters X belongs to "
        f"its raster {raster!r}",
        col,
    )


def _label_lookup(tree: dict[str, Any], name: str, col: str) -> _Signal | None:
    """A Structure-with-time signal by its label, unique across the file."""
    hits = []
    for var, v in tree.items():
        if isinstance(v, dict) and _is_timed(v):
            sigs = v["signals"] if isinstance(v["signals"], list) else [v["signals"]]
            for s in sigs:
                if isinstance(s, dict) and _text(s.get("label")) == name:
                    hits.append((var, v, s))
    if not hits:
        return None
    if len(hits) > 1:
        raise LogError(
            f"{len(hits)} signals are labelled {name!r} (in "
            f"{', '.join(h[0] for h in hits)}); name one as VAR.signals(k).values",
            col,
        )
    _, v, s = hits[0]
    return _Signal(_as_array(s.get("values")), _as_array(v.get("time")), None)


def _numeric(sig: _Signal, name: str, col: str, unit: str | None) -> np.ndarray:
    """The signal as a float64 vector; a struct, text, object or matrix is refused."""
    value = sig.values
    info = _opaque_info(value)
    if info is not None:
        _refuse_opaque(info[0] or name, info[1], col)
    if isinstance(value, dict):
        fields = ", ".join(list(value)[:8])
        raise LogError(f"{name!r} is a struct (fields {fields}), not a numeric vector", col)
    if isinstance(value, list):
        raise LogError(
            f"{name!r} is a struct or cell array of {len(value)} elements, not a numeric vector",
            col,
        )
    if isinstance(value, str):
        raise LogError(f"{name!r} is text, not a numeric vector", col)
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiub":
        raise LogError(f"{name!r} is not numeric (type {arr.dtype})", col)
    if arr.ndim > 1 and sum(d > 1 for d in arr.shape) > 1:
        dims = " x ".join(map(str, arr.shape))
        raise LogError(
            f"{name!r} is a [{dims}] matrix where a vector belongs; name a column "
            f"as {name}(:,k) or a row as {name}(k,:)",
            col,
        )
    if sig.unit and unit is not None and sig.unit != unit:
        raise LogError(f"{name!r} is in {sig.unit!r}, expected {unit!r}", col)
    return np.ascontiguousarray(arr.reshape(-1), dtype=np.float64)
