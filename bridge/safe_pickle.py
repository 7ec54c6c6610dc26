"""Loading pickled inputs (``.pkl``, ``.npy`` with objects) without running their code.

A pickle can name any importable callable, so ``pickle.load`` on an untrusted file can run
anything. :class:`SafeUnpickler` resolves only an allow-list of globals: numpy arrays, dtypes
and scalars, builtin containers, and torch tensor rebuilding (whose storage bytes are read by
``torch.load(weights_only=True)``). Anything else raises :class:`UnsafePickleError` naming the
global, before it is imported or called.
"""

from __future__ import annotations

import _compat_pickle
import io
import pickle
from pathlib import Path

import numpy as np

from bridge.errors import UserError

__all__ = ["SafeUnpickler", "UnsafePickleError", "load_pickle", "load_npy"]


class UnsafePickleError(UserError, pickle.UnpicklingError):
    """A pickle asked for a global that is not on the allow-list."""


def _load_storage_from_bytes(b: bytes):
    import torch

    return torch.load(io.BytesIO(b), weights_only=True)


def _encode_latin1(text, encoding="latin1"):
    if not isinstance(text, str) or encoding != "latin1":
        raise UnsafePickleError(f"_codecs.encode is allowed for latin1 byte strings only, got {encoding!r}")
    return text.encode("latin1")


def _allowed() -> dict[tuple[str, str], object]:
    import collections

    allowed = {
        ("collections", "OrderedDict"): collections.OrderedDict,
        ("builtins", "set"): set,
        ("builtins", "frozenset"): frozenset,
        ("builtins", "slice"): slice,
        ("builtins", "complex"): complex,
        ("numpy", "ndarray"): np.ndarray,
        ("numpy", "dtype"): np.dtype,
        # protocol 0-2 pickles written by Python 3 store bytes as _codecs.encode(str, "latin1")
        ("_codecs", "encode"): _encode_latin1,
    }
    # numpy moved its internals from numpy.core to numpy._core in 2.0; files carry either name.
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        allowed[(mod, "_reconstruct")] = None
        allowed[(mod, "scalar")] = None
    for mod in ("numpy.core.numeric", "numpy._core.numeric"):
        allowed[(mod, "_frombuffer")] = None
    for name in ("Float64DType", "Float32DType", "Int64DType", "Int32DType", "BoolDType", "ObjectDType",
                 "StrDType", "UInt8DType", "Float16DType", "Int16DType", "UInt32DType", "UInt64DType"):
        allowed[("numpy.dtypes", name)] = None
    allowed[("torch._utils", "_rebuild_tensor_v2")] = None
    allowed[("torch._utils", "_rebuild_tensor")] = None
    allowed[("torch._utils", "_rebuild_parameter")] = None
    allowed[("torch.storage", "_load_from_bytes")] = _load_storage_from_bytes
    return allowed


class SafeUnpickler(pickle.Unpickler):
    """``pickle.Unpickler`` that resolves only allow-listed globals.

    ``extra`` maps further ``(module, name)`` pairs to the objects to use instead (e.g. a
    stand-in class for a library the file was written with).
    """

    @staticmethod
    def python3_name(module: str, name: str) -> tuple[str, str]:
        """Python 2 names (``copy_reg``, ``__builtin__``) as Python 3 knows them, as
        ``pickle`` does for protocols below 3 before it resolves a global (the mapping only
        covers Python 2 names, so applying it to any protocol changes nothing else)."""
        if (module, name) in _compat_pickle.NAME_MAPPING:
            return _compat_pickle.NAME_MAPPING[(module, name)]
        return _compat_pickle.IMPORT_MAPPING.get(module, module), name

    def __init__(self, file, *, extra: dict | None = None, source: str = "pickle"):
        super().__init__(file, encoding="latin1")
        self._allowed = _allowed()
        self._extra = dict(extra or {})
        self._source = source

    def find_class(self, module: str, name: str):
        module, name = self.python3_name(module, name)
        key = (module, name)
        if key in self._extra:
            return self._extra[key]
        if key in self._allowed:
            obj = self._allowed[key]
            # Resolve lazily and only for names on the list, so no other module is imported.
            return obj if obj is not None else super().find_class(module, name)
        raise UnsafePickleError(
            f"{self._source}: refusing to load global '{module}.{name}': only numpy arrays, builtin "
            "containers and torch tensors are allowed in pickled inputs"
        )


def load_pickle(path, *, extra: dict | None = None):
    """Load a ``.pkl`` file through :class:`SafeUnpickler`."""
    path = Path(path)
    with open(path, "rb") as f:
        return SafeUnpickler(f, extra=extra, source=str(path)).load()


def load_npy(path):
    """Load a ``.npy`` file; object arrays (pickled dicts, as MDM writes) go through the safe unpickler.

    A 0-d object array holding one object (``np.save(path, dict)``) is returned as that object.
    """
    path = Path(path)
    with open(path, "rb") as f:
        try:
            version = np.lib.format.read_magic(f)
        except ValueError as e:
            raise ValueError(f"{path}: not a .npy file ({e})") from None
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, fortran, dtype = read_header(f)
        if not dtype.hasobject:
            f.seek(0)
            return np.lib.format.read_array(f, allow_pickle=False)
        arr = SafeUnpickler(f, source=str(path)).load()
    if isinstance(arr, np.ndarray) and arr.dtype.hasobject and arr.shape == ():
        return arr.item()
    return arr
