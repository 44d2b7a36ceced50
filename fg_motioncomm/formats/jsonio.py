"""JSON files of the project: strict reading, atomic writing and field-by-field validation.

Every file format of ``CONVENTIONS.md`` (codebook, episode log, trace, ...) is JSON. This module
holds what they share:

- :func:`read_json` turns every way a file can be unusable (missing, unreadable, not UTF-8, not
  JSON, a duplicated key) into one :class:`~fg_motioncomm.errors.InputError` line naming the file.
- :func:`write_json_atomic` never leaves a half-written file behind: the text is serialised
  first (``NaN`` and infinities refused), written to a temporary file in the target directory,
  flushed to disk and moved over the target in one ``os.replace``.
- The validators (:func:`finite_array`, :func:`spd_matrix`, :func:`check_keys`, ...) convert parsed
  JSON into numbers and arrays, and refuse anything else with a one-line message that starts with
  the field's path (``steps[3].z``, ``codebook.classes.wide[2]``) and shows the offending value,
  abbreviated when long. ``json.loads`` accepts the non-standard tokens ``NaN`` and ``Infinity``,
  so finiteness is checked here, value by value.
"""

from __future__ import annotations

import contextlib
import json
import math
import numbers
import os
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO, TypeVar

import numpy as np

from fg_motioncomm.errors import InputError
from fg_motioncomm.geometry import Array

#: Longest rendering of an offending value in a message before it is abbreviated.
VALUE_LIMIT = 60
#: Longest line :func:`dumps_json` keeps on one line.
LINE_LIMIT = 100
#: Relative tolerance of the symmetry check of :func:`check_spd`.
SYMMETRY_RTOL = 1e-9

Shape = tuple[int | None, ...]


# ----------------------------------------------------------------------------- reading, writing


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """``object_pairs_hook`` that refuses an object with a repeated key (json keeps the last one)."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out


class _DuplicateKey(Exception):
    """Raised from inside the JSON decoder; carries the repeated key."""


def read_json(path: str | os.PathLike[str]) -> Any:
    """Parse a JSON file.

    Parameters
    ----------
    path : str or path-like
        The file to read (UTF-8 JSON).

    Returns
    -------
    object
        The parsed value (``dict``, ``list``, ``str``, ``int``, ``float``, ``bool`` or ``None``).
        ``NaN`` / ``Infinity`` tokens are parsed to floats: check finiteness with the validators.

    Raises
    ------
    InputError
        One line naming the file and the problem, e.g.
        ``log.json: not valid JSON (line 3, column 5: Expecting ',' delimiter)``.
    """
    name = os.fspath(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{name}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{name}: is a directory, not a JSON file") from None
    except PermissionError:
        raise InputError(f"{name}: permission denied") from None
    except UnicodeDecodeError as err:
        raise InputError(f"{name}: not valid JSON (not UTF-8 text at byte {err.start})") from None
    except OSError as err:
        raise InputError(f"{name}: cannot read ({err.strerror or err})") from None
    try:
        return json.loads(text, object_pairs_hook=_no_duplicate_keys)
    except json.JSONDecodeError as err:
        raise InputError(f"{name}: not valid JSON (line {err.lineno}, column {err.colno}: {err.msg})") from None
    except _DuplicateKey as err:
        raise InputError(f"{name}: duplicate key {err.args[0]!r} in one JSON object") from None
    except RecursionError:
        raise InputError(f"{name}: not valid JSON (nested too deeply)") from None


T = TypeVar("T")


def new_file_mode() -> int:
    """Permissions of a new output file: ``0666`` less the process umask (``0644`` under umask 022).

    Every writer (JSON, PNG, GIF, MP4) gives its files this mode, as ``open`` would; the temporary
    files they are written through start as ``0600``.
    """
    try:  # Linux: read the umask without changing it (changing it races with other threads)
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def _mode_for(target: Path) -> int:
    """The mode to give ``target``: its own when it exists (a replaced file keeps it), else :func:`new_file_mode`."""
    try:
        return target.stat().st_mode & 0o777
    except OSError:
        return new_file_mode()


def check_output_path(path: str | os.PathLike[str], option: str = "path") -> Path:
    """Refuse, before any work, an output file name that cannot be written; nothing is created.

    Parameters
    ----------
    path : path
        The file a command will write (its missing parent folders would be created then).
    option : str
        The parameter that gave it, named in the message.

    Raises
    ------
    InputError
        ``path`` is a folder, or its nearest existing ancestor is a file or not writable.
    """
    target = Path(path)
    if target.is_dir():
        raise InputError(f"{option}: {os.fspath(target)!r} is a folder, not a file name")
    if target.exists() and not os.access(target, os.W_OK):
        raise InputError(f"{option}: cannot write {os.fspath(target)!r}: permission denied")
    check_output_folder(target.parent, option, what=os.fspath(target))
    return target


def check_output_folder(path: str | os.PathLike[str], option: str = "path", what: str | None = None) -> Path:
    """Refuse an output folder that cannot be created or written; nothing is created.

    Raises
    ------
    InputError
        ``path`` (or its nearest existing ancestor) is a file, or is not writable.
    """
    folder = Path(path)
    shown = what if what is not None else os.fspath(folder)
    ancestor = folder
    while not ancestor.exists():
        if ancestor.parent == ancestor:
            break
        ancestor = ancestor.parent
    if ancestor.exists() and not ancestor.is_dir():
        raise InputError(f"{option}: cannot write {shown!r}: {os.fspath(ancestor)!r} is a file, not a folder")
    if ancestor.exists() and not os.access(ancestor, os.W_OK | os.X_OK):
        raise InputError(f"{option}: cannot write {shown!r}: permission denied in {os.fspath(ancestor)!r}")
    return folder


def safe_file_stem(name: str, fallback: str = "unnamed") -> str:
    """A file name built from a user-given name that stays in the folder it is put in.

    Letters and digits of any script, ``-``, ``_`` and ``.`` are kept; every other run of
    characters (path separators, spaces, control characters, ``..``) becomes one ``_``; leading
    dots and underscores go (no hidden files, no ``..``). An empty result is ``fallback``.

    Examples
    --------
    >>> safe_file_stem("../../x")
    'x'
    >>> safe_file_stem("paper-ellipses")
    'paper-ellipses'
    """
    import re

    stem = re.sub(r"[^\w.-]+", "_", str(name))
    stem = re.sub(r"\.{2,}", "_", stem).lstrip("._")[:100]
    return stem or fallback


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str], option: str = "path") -> Iterator[Path]:
    """Yield a temporary file next to ``path``; on success it replaces ``path``, on failure it goes.

    For writers that need a file name (matplotlib, Pillow, OpenCV). A ``path`` that is a folder,
    or a folder that cannot be created or written, is an :class:`InputError` naming ``option``;
    nothing is left behind either way.

    Examples
    --------
    >>> with atomic_output("fig.png") as tmp:      # doctest: +SKIP
    ...     fig.savefig(tmp)
    """
    target = Path(path)
    if target.is_dir():
        raise InputError(f"{option}: {os.fspath(target)!r} is a folder, not a file name")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=f".tmp{target.suffix}", dir=target.parent)
        os.close(fd)
    except OSError as err:
        raise InputError(f"{option}: cannot write {os.fspath(target)!r}: {err.strerror or err}") from None
    tmp = Path(name)
    mode = _mode_for(target)
    try:
        yield tmp
        os.chmod(tmp, mode)
        os.replace(tmp, target)
    except OSError as err:
        raise InputError(f"{option}: cannot write {os.fspath(target)!r}: {err.strerror or err}") from None
    finally:
        if tmp.exists():
            tmp.unlink()


def load_validated(path: str | os.PathLike[str], parse: Callable[[Any], T]) -> T:
    """Read a JSON file and validate it with ``parse``; a refusal is prefixed with the file.

    Raises
    ------
    InputError
        One line: ``<path>: <field>: <problem>`` (or the file error of :func:`read_json`).
    """
    d = read_json(path)
    try:
        return parse(d)
    except InputError as err:
        raise InputError(f"{os.fspath(path)}: {err}") from None


def _plain(obj: Any) -> Any:
    """Plain-Python copy of ``obj``: ndarrays and numpy scalars become lists and numbers."""
    if isinstance(obj, Mapping):
        out = {}
        for key, value in obj.items():
            if not isinstance(key, str):
                raise TypeError(f"JSON object keys must be strings, got {key!r}")
            out[key] = _plain(value)
        return out
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    return obj


def dumps_json(obj: Any, indent: int = 0, lead: int = 0) -> str:
    """Serialise to JSON text, one value per line only where a line would be too long.

    Short containers (a waypoint, a row of a matrix, a step) stay on one line; longer ones are
    broken up with an indent of 2, so the files read well and diff well. NumPy arrays and
    scalars are accepted.

    Parameters
    ----------
    obj : object
        JSON-compatible value.
    indent : int
        Indent of the line the value starts on (a value nested in a file written piece by piece,
        as :class:`~fg_motioncomm.formats.trace.TraceWriter` does).
    lead : int
        Characters before the value on its first line (its key).

    Raises
    ------
    ValueError
        If any number is ``NaN`` or infinite (JSON has no such numbers).
    """

    def encode(node: _Node, indent: int, lead: int = 0) -> str:
        # indent: of the line the value starts on; lead: characters before it on that line (a key)
        flat, keys, children = node
        if indent + lead + len(flat) <= LINE_LIMIT or not children:
            return flat
        pad, inner = " " * indent, " " * (indent + 2)
        if keys is not None:
            pairs = zip(keys, children, strict=True)
            items = [inner + key + encode(child, indent + 2, len(key)) for key, child in pairs]
            return "{\n" + ",\n".join(items) + "\n" + pad + "}"
        return "[\n" + ",\n".join(inner + encode(child, indent + 2) for child in children) + "\n" + pad + "]"

    return encode(_flatten(_plain(obj)), indent, lead)


#: A value's one-line JSON text, its keys (``'"name": '``, objects only) and its children's nodes.
_Node = tuple[str, "list[str] | None", "list[_Node] | None"]


def _flatten(value: Any) -> _Node:
    """The one-line text of ``value`` (exactly ``json.dumps(value)``), built once from its children's.

    Every number is rendered once, however deep it sits (``json.dumps`` of each container in turn
    would render it once per level); :func:`dumps_json` then only decides where to break lines.
    """
    if isinstance(value, dict):
        keys = [json.dumps(k, ensure_ascii=False) + ": " for k in value]
        children = [_flatten(v) for v in value.values()]
        return "{" + ", ".join(k + c[0] for k, c in zip(keys, children, strict=True)) + "}", keys, children
    if isinstance(value, list):
        children = [_flatten(v) for v in value]
        return "[" + ", ".join(c[0] for c in children) + "]", None, children
    if type(value) is float:
        if not math.isfinite(value):
            raise ValueError(f"Out of range float values are not JSON compliant: {value!r}")
        return float.__repr__(value), None, None
    return json.dumps(value, allow_nan=False, ensure_ascii=False), None, None


def read_spec_file(path: str | os.PathLike[str], read: Callable[[Any, str], T], kind: str, presets: Iterable[str]) -> T:
    """A spec read from a JSON file by ``read(obj, where)``; a missing file is one line that lists the presets."""
    where = os.fspath(path)
    if not os.path.exists(where):
        raise InputError(f"{where}: no such {kind} file (or give a preset: {', '.join(presets)})")
    return read(read_json(path), where)


def resolve_named(text: str, presets: Mapping[str, T], read: Callable[[Any, str], T], kind: str) -> T:
    """A spec by preset name, else from the file ``text`` (:func:`read_spec_file`).

    A name without a file extension that is neither a preset nor a file is refused as an unknown
    preset (``decoder: unknown preset 'papr' (choose from default, paper, ...)``).
    """
    if text in presets:
        return presets[text]
    if os.path.splitext(text)[1] == "" and not os.path.exists(text):
        names = ", ".join(presets)
        raise InputError(f"{kind}: unknown preset {text!r} (choose from {names}, or give a file)")
    return read_spec_file(text, read, kind, presets)


def json_differences(old: Any, new: Any, key: str = "") -> list[str]:
    """``"key: old -> new"`` (dotted keys, JSON values, sorted) for every value that differs between two
    JSON objects; a group present on one side only (or ``null`` on the other) is one entry."""
    if isinstance(old, dict) and isinstance(new, dict):
        keys = sorted(old.keys() | new.keys())
        return [line for k in keys for line in json_differences(old.get(k), new.get(k), f"{key}{k}.")]
    return [] if old == new else [f"{key.rstrip('.') or 'value'}: {json.dumps(old)} -> {json.dumps(new)}"]


def write_json_atomic(path: str | os.PathLike[str], obj: Any) -> None:
    """Write ``obj`` as JSON to ``path`` so that readers see the old file or the new one, whole.

    The text is built first (``NaN``/infinite numbers refused), then written through
    :func:`atomic_text_file`. Missing parent directories are created. A new file gets
    :func:`new_file_mode` (0644 under umask 022); a replaced file keeps its mode.

    Parameters
    ----------
    path : str or path-like
        Target file.
    obj : object
        JSON-compatible value; ndarrays and numpy scalars are converted.

    Raises
    ------
    ValueError
        ``obj`` holds a non-finite number or a non-JSON type (nothing is written).
    InputError
        The file cannot be written (one line naming it).
    """
    try:
        text = dumps_json(obj) + "\n"
    except (TypeError, ValueError) as err:
        raise ValueError(f"{os.fspath(path)}: cannot write as JSON: {err}") from err
    with atomic_text_file(path) as fh:
        fh.write(text)


@contextlib.contextmanager
def atomic_text_file(path: str | os.PathLike[str]) -> Iterator[TextIO]:
    """A text file to write ``path`` through: a temporary file that replaces ``path`` when the block ends.

    The temporary file is in the target's folder (created if missing); at the end it is
    ``fsync``-ed, given the mode of :func:`write_json_atomic` and moved over ``path`` with
    ``os.replace``. If the block raises, the temporary file is removed and ``path`` is untouched.

    Raises
    ------
    InputError
        The file cannot be written (one line naming it).
    """
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        mode = _mode_for(target)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as err:
        raise InputError(f"{os.fspath(path)}: cannot write ({err.strerror or err})") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, target)
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError):
            raise InputError(f"{os.fspath(path)}: cannot write ({err.strerror or err})") from None
        raise
    _fsync_directory(target.parent)


def _fsync_directory(directory: Path) -> None:
    """Make the rename durable where the platform allows it (POSIX); best effort."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# ----------------------------------------------------------------------------- messages


def _render(value: Any) -> str:
    """JSON-like rendering with Python-style strings: ``[0, NaN, 1]``, ``'square'``, ``null``."""
    if value is None:
        return "null"
    if isinstance(value, bool | np.bool_):
        return "true" if value else "false"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        x = float(value)
        if math.isnan(x):
            return "NaN"
        if math.isinf(x):
            return "Infinity" if x > 0 else "-Infinity"
        return repr(x)
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, np.ndarray):
        return _render(value.tolist())
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k!r}: {_render(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_render(v) for v in value) + "]"
    return repr(value)


def short_repr(value: Any, limit: int = VALUE_LIMIT) -> str:
    """Render an offending value for a one-line message, abbreviated to about ``limit`` characters.

    Examples
    --------
    >>> short_repr([0, float("nan"), 1])
    '[0, NaN, 1]'
    """
    text = _render(value).replace("\n", " ")
    if len(text) <= limit:
        return text
    size = f" ({len(value)} entries)" if isinstance(value, Sequence | np.ndarray) and not isinstance(value, str) else ""
    return text[: limit - 3] + "..." + size


def join_list(names: Iterable[str]) -> str:
    """``wide, narrow, tilted``: names for a message."""
    return ", ".join(names)


# ----------------------------------------------------------------------------- validators


def _is_number(value: Any) -> bool:
    """A real number that is not a boolean (``true`` is not ``1`` in these files)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def describe_shape(shape: Shape) -> str:
    """What :func:`finite_array` expects, in words: ``9 finite numbers``, ``a 9 x 9 array ...``."""
    dims = ["N" if d is None else str(d) for d in shape]
    if len(shape) == 0:
        return "a finite number"
    if len(shape) == 1:
        return "a list of finite numbers" if shape[0] is None else f"{shape[0]} finite numbers"
    return f"a {' x '.join(dims)} array of finite numbers"


def finite_number(value: Any, field: str) -> float:
    """A finite real number (not a boolean, not ``NaN``/``Infinity``).

    Raises
    ------
    InputError
        ``"{field}: expected a finite number, got {value}"``.
    """
    if not _is_number(value) or not math.isfinite(float(value)):
        raise InputError(f"{field}: expected a finite number, got {short_repr(value)}")
    return float(value)


def positive_int(value: Any, field: str) -> int:
    """A positive integer (``640``; not ``640.0``, ``"640"`` or ``true``)."""
    if not isinstance(value, numbers.Integral) or isinstance(value, bool | np.bool_) or int(value) <= 0:
        raise InputError(f"{field}: expected a positive integer, got {short_repr(value)}")
    return int(value)


def expect_str(value: Any, field: str) -> str:
    """A non-empty string."""
    if not isinstance(value, str) or not value:
        raise InputError(f"{field}: expected a non-empty string, got {short_repr(value)}")
    return value


def expect_object(value: Any, field: str) -> dict[str, Any]:
    """A JSON object (``dict``)."""
    if not isinstance(value, Mapping):
        raise InputError(f"{field}: expected a JSON object, got {short_repr(value)}")
    return dict(value)


def expect_list(value: Any, field: str, length: int | None = None, what: str = "entries") -> list[Any]:
    """A JSON array, of exactly ``length`` entries when given."""
    if not isinstance(value, list | tuple):
        raise InputError(f"{field}: expected a list of {what}, got {short_repr(value)}")
    if length is not None and len(value) != length:
        raise InputError(f"{field}: expected {length} {what}, got {len(value)}")
    return list(value)


def check_keys(
    obj: Mapping[str, Any],
    field: str,
    required: Iterable[str],
    optional: Iterable[str] = (),
    noun: str = "key",
    listing: str | None = None,
) -> None:
    """Refuse a missing required key or a key that is neither required nor optional.

    Unknown keys are refused rather than ignored: a misspelt optional key (``"prios"``) would
    otherwise silently change what a file means. An unknown key is reported before a missing
    one, since a misspelt key is usually both.

    Parameters
    ----------
    obj : mapping
    field : str
        Where ``obj`` is (the start of every message).
    required, optional : iterable of str
    noun : str
        What a key is called in the messages (``"key"``, ``"class"``).
    listing : str, optional
        Ends the unknown-key message (default ``"expected <the allowed keys>"``).
    """
    required = tuple(required)
    allowed = required + tuple(optional)
    for key in obj:
        if key not in allowed:
            raise InputError(f"{field}: unknown {noun} {key!r} ({listing or 'expected ' + join_list(allowed)})")
    for key in required:
        if key not in obj:
            raise InputError(f"{field}: missing {noun} {key!r}")


def class_map(value: Any, field: str, names: Sequence[str], listing: str) -> dict[str, Any]:
    """A ``{class: value}`` object whose keys are exactly ``names``.

    ``listing`` ends the unknown-class message, e.g. ``"classes are a, b"``.
    """
    d = expect_object(value, field)
    check_keys(d, field, names, noun="class", listing=listing)
    return d


def check_format(obj: Mapping[str, Any], field: str, tag: str) -> None:
    """The ``format`` tag must be exactly ``tag`` (e.g. ``fgmc-codebook/1``)."""
    if "format" not in obj:
        raise InputError(f"{field}.format: missing (expected {tag!r})")
    if obj["format"] != tag:
        raise InputError(f"{field}.format: expected {tag!r}, got {short_repr(obj['format'])}")


def finite_array(value: Any, field: str, shape: Shape, what: str | None = None) -> Array:
    """Convert nested lists of numbers to a float array of the given shape, or refuse.

    Parameters
    ----------
    value : object
        Parsed JSON (nested lists) or an array.
    field : str
        Path of the value in its file, used as the message prefix (``noise.Q``, ``steps[3].z``).
    shape : tuple of int or None
        Expected shape; ``None`` accepts any length along that axis.
    what : str, optional
        Words for the expected value of the innermost level (default from :func:`describe_shape`),
        e.g. ``"[x, y, z] finite numbers"``.

    Returns
    -------
    ndarray of float, shape ``shape``
        A new, writable array.

    Raises
    ------
    InputError
        ``"{field}: expected {what}, got {value}"``. For arrays of two or more axes the message
        points at the first bad row (``noise.Q[3]: expected 9 finite numbers, got [...]``).
    """
    shape = tuple(shape)
    if isinstance(value, np.ndarray) and value.dtype.kind in "iuf":
        arr = value.astype(float)
        if _shape_matches(arr.shape, shape) and np.all(np.isfinite(arr)):
            return arr
        value = value.tolist()  # fall through for the message
    expected = what or describe_shape(shape)
    if len(shape) == 0:
        if not _is_number(value) or not math.isfinite(float(value)):
            raise InputError(f"{field}: expected {expected}, got {short_repr(value)}")
        return np.array(float(value))
    if not isinstance(value, list | tuple | np.ndarray) or (shape[0] is not None and len(value) != shape[0]):
        raise InputError(f"{field}: expected {expected}, got {short_repr(value)}")
    if len(shape) == 1:
        bad = [i for i, v in enumerate(value) if not (_is_number(v) and math.isfinite(float(v)))]
        if bad:
            shown = short_repr(value)
            if shown != _render(value):  # abbreviated: the bad entry may be cut off, name it
                shown += f", [{bad[0]}] = {short_repr(value[bad[0]])}"
            raise InputError(f"{field}: expected {expected}, got {shown}")
        return np.array([float(v) for v in value], dtype=float)
    rows = [finite_array(row, f"{field}[{i}]", shape[1:], what) for i, row in enumerate(value)]
    if not rows:
        return np.zeros((0,) + tuple(0 if d is None else d for d in shape[1:]))
    return np.stack(rows)


def _shape_matches(actual: tuple[int, ...], expected: Shape) -> bool:
    return len(actual) == len(expected) and all(e is None or a == e for a, e in zip(actual, expected, strict=True))


def check_spd(matrix: Array, field: str) -> None:
    """Refuse a matrix that is not symmetric positive definite (a Cholesky attempt decides).

    Symmetry is required to a relative tolerance of :data:`SYMMETRY_RTOL`.

    Raises
    ------
    InputError
        ``noise.Q: not symmetric positive definite (smallest eigenvalue -0.3)`` or
        ``noise.Q: not symmetric ([0][1] = 0.1 but [1][0] = 0.2)``.
    """
    A = np.asarray(matrix, dtype=float)
    scale = max(1.0, float(np.max(np.abs(A)))) if A.size else 1.0
    asym = np.abs(A - A.T)
    if asym.size and float(np.max(asym)) > SYMMETRY_RTOL * scale:
        i, j = np.unravel_index(int(np.argmax(asym)), A.shape)
        a_ij, a_ji = float(A[i, j]), float(A[j, i])
        raise InputError(f"{field}: not symmetric ([{i}][{j}] = {a_ij!r} but [{j}][{i}] = {a_ji!r})")
    try:
        np.linalg.cholesky(A)
    except np.linalg.LinAlgError:
        smallest = float(np.min(np.linalg.eigvalsh(A)))
        raise InputError(f"{field}: not symmetric positive definite (smallest eigenvalue {smallest:.3g})") from None


def spd_matrix(value: Any, field: str, n: int) -> Array:
    """An ``n x n`` symmetric positive definite matrix of finite numbers (:func:`finite_array` + :func:`check_spd`)."""
    A = finite_array(value, field, (n, n))
    check_spd(A, field)
    return A


def read_only(a: Array) -> Array:
    """Mark an array read-only and return it (immutable dataclass fields)."""
    a.setflags(write=False)
    return a
