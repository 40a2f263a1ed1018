"""Exact, pickle-free files for fitted activity models: :func:`save_model` / :func:`load_model`.

Any fitted object of :mod:`activity` (an :class:`~activity.hhmm.HierarchicalHMM`, an
:class:`~activity.hhmm.OnlineFilter` mid-stream, every model of :mod:`activity.baselines`, a model
holding scikit-learn estimators or torch networks) is stored by walking its state (``__dict__``
and ``__slots__``) recursively; nothing is refitted on load and nothing but allow-listed classes
is constructed. The walker needs no knowledge of the models' attributes, so a model that gains an
attribute (a scaler, a prior, a network) is stored without changes here.

Format (``SCHEMA_VERSION`` 1)
-----------------------------
A folder, or one uncompressed zip file (a path ending in ``.zip``), holding::

    model.json          format, schema version, library versions, the object tree, sha256 of the
                        other files
    arrays.npz          every numpy array and numpy scalar of the state (``allow_pickle=False``)
    sklearn-<n>.skops   each scikit-learn object, in skops' secure format
    torch.safetensors   state dicts of torch modules (keys ``m<n>.<name>``) and loose tensors

The object tree is JSON. Conventions of the tree:

- ``None``, ``bool``, ``int``, ``str`` and finite ``float`` are JSON values (a float's ``repr``
  round-trips exactly); everything else is an object with a type tag ``"$"``: ``float``
  (``nan``/``inf``/``-inf``), ``list``, ``tuple``, ``set``, ``frozenset``, ``dict`` (a list of
  ``[key, value]`` pairs, so keys may be floats or tuples), ``bytes``, ``complex``, ``slice``,
  ``range``, ``array`` / ``npscalar`` (a key of ``arrays.npz`` with its dtype and shape),
  ``dtype``, ``rng`` (numpy ``Generator`` / ``RandomState`` state), ``obj`` (an instance of an
  allow-listed class by ``"module:qualname"``, with its state), ``class``, ``enum``,
  ``namedtuple``, ``sklearn``, ``torch_module``, ``tensor``, ``torch_dtype``, ``torch_device``,
  and ``ref`` (a second reference to an object, list, dict or array already stored, so shared
  objects stay shared and cycles are allowed).
- An object's state is its ``__dict__`` and ``__slots__``, or what its class's own
  ``__getstate__`` returns (a dict: the standard way for a class to leave caches out); on load
  the class's ``__setstate__`` receives it if the class defines one.
- Allow-list: classes defined in a module under ``activity`` (or under ``allowed_modules``),
  numpy dtypes, numpy random generators. On load a class name is resolved by importing that
  module only and checking that the name really is a class defined there; any other name is an
  :class:`UnknownClassError`. Instances are created with ``cls.__new__`` and their state set
  directly: neither ``__init__`` nor ``fit`` runs.
- scikit-learn objects go through ``skops.io``: every type skops does not trust by default must be
  in :data:`SKOPS_TRUSTED` (or ``trusted=``), checked at save and again at load
  (:class:`UntrustedTypeError`).
- A torch ``nn.Module`` (its class allow-listed) must carry ``init_kwargs``, a dict of its
  constructor's arguments: it is rebuilt as ``cls(**init_kwargs)``, then its state dict is
  loaded strictly and its train/eval mode restored. Other attributes a module sets after
  construction are not stored.
- Functions, lambdas, methods, generators, modules, files and objects of other classes are an
  :class:`UnsupportedValueError` at save time, naming the attribute path.

Loading validates schema, file hashes, the allow-list and every array's dtype and shape
(:class:`ArrayMismatchError`); all problems are :class:`ModelFileError` subclasses. Writes are
atomic (:mod:`activity._atomic`).
"""

from __future__ import annotations

import base64
import enum
import hashlib
import importlib
import io
import json
import logging
import math
import sys
import types
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import MISSING, fields, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from activity._atomic import atomic_write_bytes

log = logging.getLogger(__name__)

__all__ = [
    "SCHEMA_VERSION",
    "SKOPS_TRUSTED",
    "ArrayMismatchError",
    "ModelFileError",
    "PersistError",
    "UnknownClassError",
    "UnsupportedValueError",
    "UntrustedTypeError",
    "load_model",
    "save_model",
]

FORMAT = "activity.persist"
SCHEMA_VERSION = 1
MANIFEST = "model.json"
ARRAYS = "arrays.npz"
TORCH = "torch.safetensors"
#: largest model.json and largest other member read (bytes)
MAX_MANIFEST_BYTES = 64 * 2**20
MAX_MEMBER_BYTES = 8 * 2**30
#: deepest nesting of the object tree
MAX_DEPTH = 200
#: scikit-learn (and numpy) types that skops does not trust by default and that activity's models
#: hold (calibrated SVMs, trees of tree ensembles); anything else needs ``trusted=``
SKOPS_TRUSTED: tuple[str, ...] = (
    "numpy.dtype",
    "sklearn.calibration._CalibratedClassifier",
    "sklearn.calibration._SigmoidCalibration",
    "sklearn.isotonic.IsotonicRegression",
    "sklearn.tree._tree.Tree",
    "sklearn._loss.loss.HalfBinomialLoss",
    "sklearn._loss.loss.HalfMultinomialLoss",
    "sklearn._loss.link.LogitLink",
    "sklearn._loss.link.MultinomialLogit",
    "sklearn.neighbors._kd_tree.KDTree",
    "sklearn.neighbors._ball_tree.BallTree",
    "sklearn.ensemble._hist_gradient_boosting.predictor.TreePredictor",
    "sklearn.ensemble._hist_gradient_boosting.binning._BinMapper",
)
_BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")


class PersistError(ValueError):
    """Base class of the errors of :mod:`activity.persist`."""


class UnsupportedValueError(PersistError, TypeError):
    """At save time: the state holds a value the format cannot store (names the attribute path)."""


class ModelFileError(PersistError):
    """At load time: the file or folder is malformed, tampered with or of another schema."""


class UnknownClassError(ModelFileError):
    """The file names a class outside the allow-list (nothing was constructed)."""


class ArrayMismatchError(ModelFileError):
    """A stored array is missing or has another dtype or shape than the object tree records."""


class UntrustedTypeError(ModelFileError):
    """A skops member holds a type that is not in the trusted list."""


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------
def _class_name(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


def _in_modules(module: str, allowed: Sequence[str]) -> bool:
    return any(module == m or module.startswith(m + ".") for m in allowed)


def _top_module(obj: Any) -> str:
    return type(obj).__module__.split(".")[0]


def _torch() -> Any:
    """The torch module when it is already imported (state holding torch objects imports it)."""
    return sys.modules.get("torch")


def _slots(cls: type) -> list[str]:
    out: list[str] = []
    for c in cls.__mro__:
        s = c.__dict__.get("__slots__", ())
        for nm in (s,) if isinstance(s, str) else s:
            if nm not in ("__dict__", "__weakref__") and nm not in out:
                out.append(nm)
    return out


def _versions() -> dict[str, str]:
    out = {"python": sys.version.split()[0], "numpy": np.__version__}
    for name in ("sklearn", "skops", "torch", "safetensors"):
        mod = sys.modules.get(name)
        if mod is not None:
            out[name] = str(getattr(mod, "__version__", "?"))
    return out


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


_NOT_STORABLE = (types.FunctionType, types.BuiltinFunctionType, types.MethodType, types.LambdaType,
                 types.GeneratorType, types.CoroutineType, types.AsyncGeneratorType, types.ModuleType,
                 types.CodeType, types.FrameType, io.IOBase)


# ---------------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------------
class _Writer:
    def __init__(self, allowed: Sequence[str], trusted: Iterable[str]) -> None:
        self.allowed = tuple(allowed)
        self.trusted = frozenset(SKOPS_TRUSTED) | frozenset(trusted)
        self.arrays: dict[str, np.ndarray] = {}
        self.blobs: dict[str, bytes] = {}
        self.tensors: dict[str, Any] = {}
        self.memo: dict[int, int] = {}
        self.keep: list[Any] = []  # keeps memoised objects alive, so their ids stay unique
        self.active: set[int] = set()

    def _ref(self, v: Any) -> dict[str, Any] | None:
        n = self.memo.get(id(v))
        return None if n is None else {"$": "ref", "id": n}

    def _new_id(self, v: Any) -> int:
        n = len(self.memo)
        self.memo[id(v)] = n
        self.keep.append(v)
        return n

    def _check_class(self, cls: type, path: str, value: Any = None) -> str:
        if not _in_modules(cls.__module__, self.allowed) or "<locals>" in cls.__qualname__:
            if callable(value) and not isinstance(value, type):
                raise UnsupportedValueError(
                    f"{path}: cannot store the callable {cls.__module__}.{cls.__qualname__} "
                    f"({repr(value)[:80]}): callables are not model state")
            raise UnsupportedValueError(
                f"{path}: cannot store an instance of {cls.__module__}.{cls.__qualname__}: expected a class "
                f"defined at module level in {self.allowed} (the allow-list), a numpy array or scalar, "
                "a scikit-learn object, a torch module or tensor, or plain data")
        return _class_name(cls)

    def enc(self, v: Any, path: str, depth: int = 0) -> Any:
        if depth > MAX_DEPTH:
            raise UnsupportedValueError(f"{path}: nesting deeper than {MAX_DEPTH} levels")
        t = type(v)
        if v is None or t in (bool, int, str):
            return v
        if t is float:
            return v if math.isfinite(v) else {"$": "float", "v": repr(v)}
        if isinstance(v, np.ndarray) or isinstance(v, np.generic):
            return self._array(v, path)
        if isinstance(v, np.dtype):
            if v.fields is not None or v.subdtype is not None or v.hasobject:
                raise UnsupportedValueError(f"{path}: cannot store the structured or object dtype {v}")
            return {"$": "dtype", "v": v.str}
        if isinstance(v, _NOT_STORABLE):
            raise UnsupportedValueError(
                f"{path}: cannot store a {t.__name__} ({getattr(v, '__qualname__', repr(v))[:80]}): functions, "
                "lambdas, methods, generators, modules and files are not model state; store the data "
                "they are computed from instead")
        if t in (list, dict, set, frozenset, tuple, bytes, bytearray, complex, slice, range):
            return self._builtin(v, path, depth)
        torch = _torch()
        if torch is not None:
            if isinstance(v, torch.nn.Module):
                return self._module(v, path)
            if isinstance(v, torch.Tensor):
                return self._tensor(v, path)
            if isinstance(v, torch.dtype):
                return {"$": "torch_dtype", "v": str(v).removeprefix("torch.")}
            if isinstance(v, torch.device):
                return {"$": "torch_device", "v": str(v)}
        if isinstance(v, np.random.Generator):
            return self._rng(v, path, "Generator", v.bit_generator, depth)
        if isinstance(v, np.random.RandomState):
            return self._rng(v, path, "RandomState", v._bit_generator, depth)
        if _top_module(v) == "sklearn":
            return self._sklearn(v, path)
        if isinstance(v, type):
            return {"$": "class", "cls": self._check_class(v, path)}
        if isinstance(v, enum.Enum):
            return {"$": "enum", "cls": self._check_class(t, path), "name": v.name}
        if isinstance(v, tuple) and hasattr(t, "_fields"):
            name = self._check_class(t, path)
            return {"$": "namedtuple", "cls": name,
                    "v": [self.enc(x, f"{path}.{f}", depth + 1) for f, x in zip(t._fields, v)]}
        if isinstance(v, (list, tuple, dict, set, frozenset, str, int, float, bytes)):
            raise UnsupportedValueError(f"{path}: cannot store {t.__qualname__}, a subclass of a built-in type")
        return self._object(v, path, depth)

    def _builtin(self, v: Any, path: str, depth: int) -> Any:
        t = type(v)
        if t is complex:
            return {"$": "complex", "v": [self.enc(v.real, path), self.enc(v.imag, path)]}
        if t in (bytes, bytearray):
            return {"$": "bytes", "v": base64.b64encode(bytes(v)).decode("ascii"), "mutable": t is bytearray}
        if t in (slice, range):
            return {"$": t.__name__, "v": [self.enc(x, path, depth + 1) for x in (v.start, v.stop, v.step)]}
        if t is tuple:  # value semantics: not memoised; a cycle through a tuple is refused
            if id(v) in self.active:
                raise UnsupportedValueError(f"{path}: a tuple that contains itself")
            self.active.add(id(v))
            try:
                return {"$": "tuple", "v": [self.enc(x, f"{path}[{i}]", depth + 1) for i, x in enumerate(v)]}
            finally:
                self.active.discard(id(v))
        ref = self._ref(v)
        if ref is not None:
            return ref
        n = self._new_id(v)
        if t is list:
            return {"$": "list", "id": n, "v": [self.enc(x, f"{path}[{i}]", depth + 1) for i, x in enumerate(v)]}
        if t is dict:
            return {"$": "dict", "id": n, "v": [[self.enc(k, f"{path}.<key {k!r}>", depth + 1),
                                                 self.enc(x, f"{path}[{k!r}]", depth + 1)] for k, x in v.items()]}
        return {"$": t.__name__, "id": n, "v": [self.enc(x, f"{path}.<item>", depth + 1) for x in v]}

    def _array(self, v: Any, path: str) -> dict[str, Any]:
        scalar = isinstance(v, np.generic)
        if not scalar:
            ref = self._ref(v)
            if ref is not None:
                return ref
        if not scalar and type(v) is not np.ndarray:
            raise UnsupportedValueError(f"{path}: cannot store the ndarray subclass {type(v).__qualname__}")
        a = np.asarray(v)
        if a.dtype.hasobject:
            raise UnsupportedValueError(f"{path}: cannot store an array of dtype object (shape {a.shape})")
        key = f"a{len(self.arrays)}"
        self.arrays[key] = a
        node = {"$": "npscalar" if scalar else "array", "key": key, "dtype": a.dtype.str, "shape": list(a.shape)}
        if not scalar:
            node["id"] = self._new_id(v)
            node["writeable"] = bool(v.flags.writeable)
        return node

    def _rng(self, v: Any, path: str, kind: str, bitgen: Any, depth: int) -> dict[str, Any]:
        name = type(bitgen).__name__
        if name not in _BIT_GENERATORS or type(bitgen).__module__.split(".")[0] != "numpy":
            raise UnsupportedValueError(f"{path}: cannot store a random generator with bit generator {name}")
        return {"$": "rng", "kind": kind, "bit_generator": name,
                "state": self.enc(bitgen.state, f"{path}.state", depth + 1)}

    def _object(self, v: Any, path: str, depth: int) -> dict[str, Any]:
        ref = self._ref(v)
        if ref is not None:
            return ref
        cls = type(v)
        name = self._check_class(cls, path, v)
        n = self._new_id(v)
        if getattr(cls, "__getstate__", object.__getstate__) is not object.__getstate__:
            raw = v.__getstate__()  # the class says what its state is (e.g. without caches)
            if not isinstance(raw, dict):
                raise UnsupportedValueError(f"{path}: {name}.__getstate__ returned a {type(raw).__name__}, "
                                            "expected a dict of attributes")
        else:
            raw = dict(getattr(v, "__dict__", {}))
            raw.update({k: getattr(v, k) for k in _slots(cls) if hasattr(v, k)})
        state: dict[str, Any] = {}
        for k, x in raw.items():
            if not isinstance(k, str) or (k.startswith("__") and k.endswith("__")):
                raise UnsupportedValueError(f"{path}: attribute name {k!r}: expected a string, not a dunder name")
            state[k] = self.enc(x, f"{path}.{k}", depth + 1)
        return {"$": "obj", "cls": name, "id": n, "state": state}

    def _sklearn(self, v: Any, path: str) -> dict[str, Any]:
        ref = self._ref(v)
        if ref is not None:
            return ref
        import skops.io as sio

        try:
            blob = sio.dumps(v)
        except Exception as exc:  # skops raises many types; name the attribute
            raise UnsupportedValueError(f"{path}: skops cannot store {type(v).__qualname__}: {exc}") from exc
        bad = sorted(set(sio.get_untrusted_types(data=blob)) - self.trusted)
        if bad:
            raise UnsupportedValueError(
                f"{path}: the scikit-learn object {type(v).__qualname__} holds types outside the trusted "
                f"list: {bad}; pass them as trusted=[...] to save_model and load_model if you trust them")
        n = self._new_id(v)
        name = f"sklearn-{sum(1 for b in self.blobs if b.startswith('sklearn-'))}.skops"
        self.blobs[name] = blob
        return {"$": "sklearn", "id": n, "file": name, "cls": f"{type(v).__module__}.{type(v).__qualname__}"}

    def _module(self, v: Any, path: str) -> dict[str, Any]:
        ref = self._ref(v)
        if ref is not None:
            return ref
        name = self._check_class(type(v), path)
        kw = getattr(v, "init_kwargs", None)
        if not isinstance(kw, dict):
            raise UnsupportedValueError(
                f"{path}: the torch module {name} needs an attribute init_kwargs (a dict of its JSON-able "
                f"constructor arguments), found {type(kw).__name__}")
        kw_node = self.enc(kw, f"{path}.init_kwargs", 1)
        n = self._new_id(v)
        prefix = f"m{n}."
        sd = v.state_dict()
        for k, t in sd.items():
            self.tensors[prefix + k] = t.detach().cpu().contiguous().clone()
        return {"$": "torch_module", "id": n, "cls": name, "init_kwargs": kw_node, "prefix": prefix,
                "keys": list(sd), "training": bool(v.training)}

    def _tensor(self, v: Any, path: str) -> dict[str, Any]:
        ref = self._ref(v)
        if ref is not None:
            return ref
        n = self._new_id(v)
        key = f"t{n}"
        self.tensors[key] = v.detach().cpu().contiguous().clone()
        return {"$": "tensor", "id": n, "key": key, "dtype": str(v.dtype).removeprefix("torch."),
                "shape": list(v.shape), "requires_grad": bool(v.requires_grad), "device": str(v.device)}


def _pack(model: Any, allowed: Sequence[str], trusted: Iterable[str]) -> dict[str, bytes]:
    """The members of a model file: ``{name: bytes}``, ``model.json`` last."""
    w = _Writer(allowed, trusted)
    try:
        root = w.enc(model, type(model).__name__)
    except RecursionError as exc:
        raise UnsupportedValueError(f"{type(model).__name__}: state nested too deeply to store") from exc
    members: dict[str, bytes] = {}
    buf = io.BytesIO()
    np.savez(buf, **w.arrays)
    members[ARRAYS] = buf.getvalue()
    members.update(w.blobs)
    if w.tensors:
        from safetensors.torch import save as st_save

        members[TORCH] = st_save(w.tensors)
    doc = {"format": FORMAT, "schema_version": SCHEMA_VERSION, "versions": _versions(),
           "class": _class_name(type(model)), "files": {k: _sha(b) for k, b in members.items()},
           "root": root}
    members[MANIFEST] = (json.dumps(doc, allow_nan=False, separators=(",", ":")) + "\n").encode()
    return members


def save_model(model: Any, path: str | Path, *, allowed_modules: Sequence[str] = ("activity",),
               trusted: Iterable[str] = ()) -> None:
    """Write the fitted ``model`` exactly, without pickle (see the module docstring for the format).

    Parameters
    ----------
    model : object
        A fitted model (any object whose state the walker can store).
    path : str or Path
        A path ending in ``.zip`` is written as one uncompressed zip file; any other path is a
        folder (created) holding the members. Every file is written atomically, ``model.json``
        last (it records the hash of every other member, so a half-written folder is detected).
    allowed_modules : sequence of str
        Module prefixes whose classes may be stored (default: :mod:`activity` only).
    trusted : iterable of str
        scikit-learn/numpy type names to trust beyond :data:`SKOPS_TRUSTED`.

    Raises
    ------
    UnsupportedValueError
        The state holds a function, lambda, generator, an object of a class outside the
        allow-list, ...; the message names the attribute path, e.g. ``HHMMClassifier.model_.fn``.
    """
    members = _pack(model, allowed_modules, trusted)
    p = Path(path)
    if p.suffix == ".zip":
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as z:
            for name, data in members.items():
                z.writestr(zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0)), data)
        atomic_write_bytes(p, buf.getvalue())
        return
    if p.exists() and not p.is_dir():
        raise FileExistsError(f"save_model: {p} exists and is not a folder (use a path ending in .zip for one file)")
    p.mkdir(parents=True, exist_ok=True)
    for name, data in members.items():
        atomic_write_bytes(p / name, data)


# ---------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------
def _read_members(p: Path) -> dict[str, bytes]:
    """``{name: bytes}`` of a model folder or zip file, each member checked for size and type."""
    if p.is_dir():
        mf = p / MANIFEST
        if not mf.is_file():
            raise ModelFileError(f"{p}: not an activity model folder (expected {MANIFEST})")
        out = {MANIFEST: _read_file(mf, MAX_MANIFEST_BYTES)}
        doc = _manifest(out[MANIFEST], p)
        for name in doc["files"]:
            f = p / name
            if "/" in name or "\\" in name or name in ("", ".", "..") or not f.is_file() or f.is_symlink():
                raise ModelFileError(f"{p}: member {name!r}: expected a regular file in the folder")
            out[name] = _read_file(f, MAX_MEMBER_BYTES)
        return out
    if not p.is_file():
        raise ModelFileError(f"{p}: no such model file or folder")
    try:
        with zipfile.ZipFile(p) as z:
            infos = z.infolist()
            names = [i.filename for i in infos]
            if len(set(names)) != len(names):
                raise ModelFileError(f"{p}: duplicate member names in the zip")
            out = {}
            for i in infos:
                limit = MAX_MANIFEST_BYTES if i.filename == MANIFEST else MAX_MEMBER_BYTES
                if i.compress_type != zipfile.ZIP_STORED or i.file_size > limit:
                    raise ModelFileError(f"{p}: member {i.filename!r}: expected an uncompressed member of at "
                                         f"most {limit} bytes, found {i.file_size} bytes, compression {i.compress_type}")
                out[i.filename] = z.read(i)
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, NotImplementedError) as exc:
        raise ModelFileError(f"{p}: not a readable activity model zip file: {exc}") from exc
    if MANIFEST not in out:
        raise ModelFileError(f"{p}: expected a member {MANIFEST}, found {sorted(out)}")
    return out


def _read_file(f: Path, limit: int) -> bytes:
    try:
        size = f.stat().st_size
        if size > limit:
            raise ModelFileError(f"{f}: expected at most {limit} bytes, found {size}")
        return f.read_bytes()
    except OSError as exc:
        raise ModelFileError(f"{f}: cannot read: {exc}") from exc


def _manifest(data: bytes, where: Path) -> dict[str, Any]:
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ModelFileError(f"{where}: {MANIFEST} is not valid JSON: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ModelFileError(f"{where}: expected an {FORMAT} {MANIFEST}, found format "
                             f"{doc.get('format') if isinstance(doc, dict) else type(doc).__name__!r}")
    if doc.get("schema_version") != SCHEMA_VERSION:
        raise ModelFileError(f"{where}: expected {FORMAT} schema_version {SCHEMA_VERSION}, found "
                             f"{doc.get('schema_version')!r}")
    if not isinstance(doc.get("files"), dict) or "root" not in doc:
        raise ModelFileError(f"{where}: {MANIFEST} lacks 'files' or 'root'")
    return doc


def _resolve_class(name: Any, allowed: Sequence[str]) -> type:
    """The class ``"module:qualname"`` if it is defined in an allowed module; else UnknownClassError."""
    if not isinstance(name, str) or name.count(":") != 1:
        raise UnknownClassError(f"class name: expected 'module:qualname', found {name!r}")
    module, qual = name.split(":")
    if not _in_modules(module, allowed) or not qual or "<" in qual:
        raise UnknownClassError(f"class {name!r} is not in the allow-list (classes of {tuple(allowed)})")
    try:
        obj: Any = importlib.import_module(module)
        for part in qual.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as exc:
        raise UnknownClassError(f"class {name!r}: not found ({exc})") from exc
    if not isinstance(obj, type) or obj.__module__ != module or obj.__qualname__ != qual:
        raise UnknownClassError(f"{name!r} is not a class defined in {module}")
    return obj


class _Reader:
    def __init__(self, members: dict[str, bytes], where: Path, allowed: Sequence[str],
                 trusted: Iterable[str]) -> None:
        self.members = members
        self.where = where
        self.allowed = tuple(allowed)
        self.trusted = frozenset(SKOPS_TRUSTED) | frozenset(trusted)
        self.memo: dict[int, Any] = {}
        self._arrays: dict[str, np.ndarray] | None = None
        self._tensors: dict[str, Any] | None = None
        self.used_tensors: set[str] = set()

    def err(self, msg: str, cls: type[ModelFileError] = ModelFileError) -> ModelFileError:
        return cls(f"{self.where}: {msg}")

    @property
    def arrays(self) -> dict[str, np.ndarray]:
        if self._arrays is None:
            try:
                with np.load(io.BytesIO(self.members[ARRAYS]), allow_pickle=False) as z:
                    self._arrays = {k: z[k] for k in z.files}
            except (KeyError, OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
                raise self.err(f"{ARRAYS}: unreadable: {exc}") from exc
        return self._arrays

    @property
    def tensors(self) -> dict[str, Any]:
        if self._tensors is None:
            if TORCH not in self.members:
                raise self.err(f"the object tree names torch tensors but there is no {TORCH}")
            try:
                import torch  # noqa: F401  (safetensors.torch needs it)
                from safetensors.torch import load as st_load

                self._tensors = st_load(self.members[TORCH])
            except Exception as exc:  # safetensors raises its own SafetensorError
                raise self.err(f"{TORCH}: unreadable: {exc}") from exc
        return self._tensors

    def _define(self, node: dict[str, Any], value: Any) -> Any:
        n = node.get("id")
        if not isinstance(n, int) or n in self.memo:
            raise self.err(f"object id {n!r} missing or defined twice")
        self.memo[n] = value
        return value

    def dec(self, node: Any, depth: int = 0) -> Any:
        if depth > MAX_DEPTH:
            raise self.err(f"object tree nested deeper than {MAX_DEPTH} levels")
        if node is None or type(node) in (bool, int, float, str):
            return node
        if not isinstance(node, dict) or not isinstance(node.get("$"), str):
            raise self.err(f"expected a tagged node, found {type(node).__name__}")
        tag = node["$"]
        fn = getattr(self, f"_d_{tag}", None)
        if fn is None:
            raise self.err(f"unknown node type {tag!r}")
        try:
            return fn(node, depth)
        except ModelFileError:
            raise
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
            raise self.err(f"malformed {tag!r} node: {type(exc).__name__}: {exc}") from exc

    def _items(self, node: dict[str, Any], depth: int) -> list[Any]:
        v = node["v"]
        if not isinstance(v, list):
            raise self.err(f"{node['$']} node: expected a list of items")
        return [self.dec(x, depth + 1) for x in v]

    # -- plain data
    def _d_float(self, node: dict[str, Any], depth: int) -> float:
        if node["v"] not in ("nan", "inf", "-inf"):
            raise self.err(f"float node: expected nan, inf or -inf, found {node['v']!r}")
        return float(node["v"])

    def _d_ref(self, node: dict[str, Any], depth: int) -> Any:
        if node.get("id") not in self.memo:
            raise self.err(f"reference to undefined object id {node.get('id')!r}")
        return self.memo[node["id"]]

    def _d_list(self, node: dict[str, Any], depth: int) -> list[Any]:
        out = self._define(node, [])
        out.extend(self._items(node, depth))
        return out

    def _d_tuple(self, node: dict[str, Any], depth: int) -> tuple[Any, ...]:
        return tuple(self._items(node, depth))

    def _d_set(self, node: dict[str, Any], depth: int) -> set[Any]:
        out = self._define(node, set())
        out.update(self._items(node, depth))
        return out

    def _d_frozenset(self, node: dict[str, Any], depth: int) -> frozenset[Any]:
        return self._define(node, frozenset(self._items(node, depth)))

    def _d_dict(self, node: dict[str, Any], depth: int) -> dict[Any, Any]:
        out = self._define(node, {})
        for pair in node["v"]:
            if not isinstance(pair, list) or len(pair) != 2:
                raise self.err("dict node: expected [key, value] pairs")
            out[self.dec(pair[0], depth + 1)] = self.dec(pair[1], depth + 1)
        return out

    def _d_bytes(self, node: dict[str, Any], depth: int) -> bytes | bytearray:
        b = base64.b64decode(node["v"], validate=True)
        return bytearray(b) if node.get("mutable") else b

    def _d_complex(self, node: dict[str, Any], depth: int) -> complex:
        re, im = self._items(node, depth)
        return complex(float(re), float(im))

    def _d_slice(self, node: dict[str, Any], depth: int) -> slice:
        return slice(*self._items(node, depth))

    def _d_range(self, node: dict[str, Any], depth: int) -> range:
        return range(*self._items(node, depth))

    # -- numpy
    def _stored(self, node: dict[str, Any]) -> np.ndarray:
        key = node["key"]
        if key not in self.arrays:
            raise self.err(f"array {key!r} missing from {ARRAYS}", ArrayMismatchError)
        a = self.arrays[key]
        if a.dtype.str != node["dtype"] or list(a.shape) != list(node["shape"]):
            raise self.err(f"array {key!r}: expected dtype {node['dtype']} shape {tuple(node['shape'])}, "
                           f"found {a.dtype.str} {a.shape}", ArrayMismatchError)
        return a

    def _d_array(self, node: dict[str, Any], depth: int) -> np.ndarray:
        a = self._stored(node)  # a fresh array of its own (each key is named once; refs share it)
        if not node.get("writeable", True):
            a.flags.writeable = False
        return self._define(node, a)

    def _d_npscalar(self, node: dict[str, Any], depth: int) -> np.generic:
        a = self._stored(node)
        if a.ndim != 0:
            raise self.err(f"numpy scalar {node['key']!r}: expected shape (), found {a.shape}", ArrayMismatchError)
        return a[()]

    def _d_dtype(self, node: dict[str, Any], depth: int) -> np.dtype:
        d = np.dtype(str(node["v"]))
        if d.hasobject or d.fields is not None:
            raise self.err(f"dtype {node['v']!r} is not a plain numeric or string dtype", UnknownClassError)
        return d

    def _d_rng(self, node: dict[str, Any], depth: int) -> Any:
        name = node["bit_generator"]
        if name not in _BIT_GENERATORS or node["kind"] not in ("Generator", "RandomState"):
            raise self.err(f"random generator {node['kind']!r}/{name!r} is not in the allow-list", UnknownClassError)
        bg = getattr(np.random, name)()
        bg.state = self.dec(node["state"], depth + 1)
        return np.random.Generator(bg) if node["kind"] == "Generator" else np.random.RandomState(bg)

    # -- objects
    def _d_class(self, node: dict[str, Any], depth: int) -> type:
        return _resolve_class(node["cls"], self.allowed)

    def _d_enum(self, node: dict[str, Any], depth: int) -> enum.Enum:
        cls = _resolve_class(node["cls"], self.allowed)
        if not issubclass(cls, enum.Enum):
            raise self.err(f"{node['cls']!r} is not an Enum", UnknownClassError)
        return cls[node["name"]]

    def _d_namedtuple(self, node: dict[str, Any], depth: int) -> tuple[Any, ...]:
        cls = _resolve_class(node["cls"], self.allowed)
        if not (issubclass(cls, tuple) and hasattr(cls, "_fields")):
            raise self.err(f"{node['cls']!r} is not a named tuple", UnknownClassError)
        return cls(*self._items(node, depth))

    def _d_obj(self, node: dict[str, Any], depth: int) -> Any:
        cls = _resolve_class(node["cls"], self.allowed)
        if issubclass(cls, (tuple, list, dict, set, frozenset, str, int, float, bytes, enum.Enum)):
            raise self.err(f"{node['cls']!r} subclasses a built-in type; cannot restore its state", UnknownClassError)
        state = node["state"]
        if not isinstance(state, dict):
            raise self.err(f"{node['cls']}: expected a state object")
        if any(not isinstance(k, str) or k.startswith("__") and k.endswith("__") for k in state):
            raise self.err(f"{node['cls']}: attribute names must be strings and not dunder names")
        obj = cls.__new__(cls)
        self._define(node, obj)
        values = {k: self.dec(x, depth + 1) for k, x in state.items()}
        if is_dataclass(cls):
            for f in fields(cls):
                if f.name in values:
                    continue
                if f.default is not MISSING:
                    values[f.name] = f.default
                elif f.default_factory is not MISSING:
                    values[f.name] = f.default_factory()
                else:
                    raise self.err(f"{node['cls']}: field {f.name!r} missing from the stored state")
                log.warning("%s: field %r not in the stored state (file older than the class); using its "
                            "default", node["cls"], f.name)
        if getattr(cls, "__setstate__", None) is not None:
            obj.__setstate__(values)
        else:
            for k, x in values.items():
                object.__setattr__(obj, k, x)
        return obj

    def _d_sklearn(self, node: dict[str, Any], depth: int) -> Any:
        import skops.io as sio

        name = node["file"]
        if name not in self.members or not name.endswith(".skops"):
            raise self.err(f"skops member {name!r} missing")
        blob = self.members[name]
        try:
            untrusted = sio.get_untrusted_types(data=blob)
        except Exception as exc:
            raise self.err(f"{name}: not a readable skops file: {exc}") from exc
        bad = sorted(set(untrusted) - self.trusted)
        if bad:
            raise self.err(f"{name}: holds types outside the trusted list: {bad} (pass trusted=[...] if you "
                           "trust them)", UntrustedTypeError)
        try:
            obj = sio.loads(blob, trusted=list(untrusted))
        except Exception as exc:  # skops raises many types
            raise self.err(f"{name}: skops could not load it: {type(exc).__name__}: {exc}") from exc
        got = f"{type(obj).__module__}.{type(obj).__qualname__}"
        if got != node["cls"]:
            raise self.err(f"{name}: expected a {node['cls']}, found {got}")
        return self._define(node, obj)

    def _d_torch_module(self, node: dict[str, Any], depth: int) -> Any:
        import torch

        cls = _resolve_class(node["cls"], self.allowed)
        if not issubclass(cls, torch.nn.Module):
            raise self.err(f"{node['cls']!r} is not a torch module", UnknownClassError)
        kw = self.dec(node["init_kwargs"], depth + 1)
        if not isinstance(kw, dict) or not all(isinstance(k, str) for k in kw):
            raise self.err(f"{node['cls']}: init_kwargs: expected a dict with string keys")
        module = cls(**kw)
        prefix = node["prefix"]
        sd = {k[len(prefix):]: t for k, t in self.tensors.items() if k.startswith(prefix)}
        if sorted(sd) != sorted(node["keys"]):
            raise self.err(f"{node['cls']}: expected state-dict keys {sorted(node['keys'])}, found {sorted(sd)}",
                           ArrayMismatchError)
        try:
            module.load_state_dict(sd, strict=True)
        except RuntimeError as exc:  # shape mismatches
            raise self.err(f"{node['cls']}: state dict does not fit the module: {exc}", ArrayMismatchError) from exc
        module.train(bool(node["training"]))
        self.used_tensors.update(prefix + k for k in sd)
        return self._define(node, module)

    def _d_tensor(self, node: dict[str, Any], depth: int) -> Any:
        key = node["key"]
        if key not in self.tensors:
            raise self.err(f"tensor {key!r} missing from {TORCH}", ArrayMismatchError)
        t = self.tensors[key]
        if str(t.dtype).removeprefix("torch.") != node["dtype"] or list(t.shape) != list(node["shape"]):
            raise self.err(f"tensor {key!r}: expected {node['dtype']} {tuple(node['shape'])}, found "
                           f"{t.dtype} {tuple(t.shape)}", ArrayMismatchError)
        t = t.clone().requires_grad_(bool(node["requires_grad"]))
        if node.get("device", "cpu") != "cpu":
            log.info("tensor %s was on %s when saved; loaded on the CPU", key, node["device"])
        self.used_tensors.add(key)
        return self._define(node, t)

    def _d_torch_dtype(self, node: dict[str, Any], depth: int) -> Any:
        import torch

        d = getattr(torch, str(node["v"]), None)
        if not isinstance(d, torch.dtype):
            raise self.err(f"{node['v']!r} is not a torch dtype", UnknownClassError)
        return d

    def _d_torch_device(self, node: dict[str, Any], depth: int) -> Any:
        import torch

        return torch.device(str(node["v"]))


def load_model(path: str | Path, *, allowed_modules: Sequence[str] = ("activity",),
               trusted: Iterable[str] = ()) -> Any:
    """Read a model written by :func:`save_model` (a folder or a ``.zip`` file); never refits.

    Parameters
    ----------
    path : str or Path
    allowed_modules : sequence of str
        Module prefixes whose classes may be constructed (default: :mod:`activity` only).
    trusted : iterable of str
        scikit-learn/numpy type names to trust beyond :data:`SKOPS_TRUSTED`.

    Returns
    -------
    The model, with the state it had when it was saved.

    Raises
    ------
    ModelFileError
        Malformed, truncated or tampered file (content hash mismatch), another schema version;
        subclasses :class:`UnknownClassError` (class outside the allow-list),
        :class:`ArrayMismatchError` (dtype or shape differs from the record),
        :class:`UntrustedTypeError` (a skops member holds an untrusted type).
    """
    p = Path(path)
    members = _read_members(p)
    doc = _manifest(members[MANIFEST], p)
    listed = set(doc["files"]) | {MANIFEST}
    if set(members) - listed and not p.is_dir():
        raise ModelFileError(f"{p}: members not listed in {MANIFEST}: {sorted(set(members) - listed)}")
    for name, h in doc["files"].items():
        if name not in members:
            raise ModelFileError(f"{p}: member {name!r} missing")
        if _sha(members[name]) != h:
            raise ModelFileError(f"{p}: member {name!r}: content hash mismatch (truncated or modified)")
    now = _versions()
    for lib, v in doc.get("versions", {}).items():
        if lib in ("sklearn", "torch") and lib in now and now[lib] != v:
            log.warning("%s: saved with %s %s, loading with %s", p, lib, v, now[lib])
    r = _Reader(members, p, allowed_modules, trusted)
    try:
        model = r.dec(doc["root"])
    except RecursionError as exc:
        raise ModelFileError(f"{p}: object tree nested too deeply") from exc
    if _class_name(type(model)) != doc.get("class"):
        raise ModelFileError(f"{p}: expected a {doc.get('class')}, found {_class_name(type(model))}")
    return model

