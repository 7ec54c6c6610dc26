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
import zipfile
import zlib
from pathlib import Path

import numpy as np

from bridge.errors import UnreadableFileError, UserError

__all__ = ["SafeUnpickler", "UnsafePickleError", "load_pickle", "load_npy", "load_npz"]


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
        try:
            return SafeUnpickler(f, extra=extra, source=str(path)).load()
        except UnsafePickleError:
            raise
        except Exception as e:  # noqa: BLE001 - a damaged pickle fails in many ways (a length of
            # gigabytes is a MemoryError); none is a bug of ours
            raise UnreadableFileError(f"{path}: not a readable pickle ({type(e).__name__}: {e})") from None


# An .npz whose members inflate to more than this, and to more than NPZ_RATIO times the file's
# size, is refused before it is read: a 3 MB zip bomb would otherwise take 15 GB.
NPZ_LIMIT = 1 << 30
NPZ_RATIO = 50


def _array_header(f, path, what):
    """(shape, fortran, dtype, header end) of the .npy stream f, or UnreadableFileError."""
    try:
        version = np.lib.format.read_magic(f)
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, fortran, dtype = read_header(f)
    except Exception as e:  # noqa: BLE001 - numpy's header parser fails in many ways (ValueError,
        # SyntaxError, tokenize's TokenError, ...) on damaged bytes; none is a bug of ours
        raise UnreadableFileError(f"{path}: {what} is not a .npy array ({type(e).__name__}: {e})") from None
    return shape, fortran, dtype, f.tell()


def _data_bytes(shape, dtype) -> int:
    n = 1
    for s in shape:
        n *= int(s)
    return n * dtype.itemsize


def load_npy(path):
    """Load a ``.npy`` file; object arrays (pickled dicts, as MDM writes) go through the safe unpickler.

    A 0-d object array holding one object (``np.save(path, dict)``) is returned as that object.
    A header that claims more data than the file holds is refused before anything is allocated.
    """
    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        shape, fortran, dtype, start = _array_header(f, path, "the file")
        if not dtype.hasobject:
            need = _data_bytes(shape, dtype)
            if need > size - start:
                raise UnreadableFileError(f"{path}: the header claims {shape} {dtype} ({need:,} bytes) but the file "
                                          f"holds {size - start:,} bytes of data (truncated or damaged)")
            f.seek(0)
            return np.lib.format.read_array(f, allow_pickle=False)
        try:
            arr = SafeUnpickler(f, source=str(path)).load()
        except UnsafePickleError:
            raise
        except Exception as e:  # noqa: BLE001 - a damaged pickle fails in many ways; none is a bug of ours
            raise UnreadableFileError(f"{path}: the pickled array cannot be read ({type(e).__name__}: {e})") from None
    if isinstance(arr, np.ndarray) and arr.dtype.hasobject and arr.shape == ():
        return arr.item()
    return arr


def load_npz(path) -> dict:
    """The arrays of a plain (non-pickled) ``.npz`` as a dict, with every member's header checked
    against what the archive holds, and the total inflated size bounded (`NPZ_LIMIT`, `NPZ_RATIO`)
    before anything is decompressed."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as z:
            infos = [i for i in z.infolist() if i.filename.endswith(".npy")]
            total = sum(i.file_size for i in infos)
            if total > NPZ_LIMIT and total > NPZ_RATIO * max(path.stat().st_size, 1):
                raise UnreadableFileError(f"{path}: its arrays would inflate to {total:,} bytes from a "
                                          f"{path.stat().st_size:,}-byte file; refused")
            out = {}
            for info in infos:
                with z.open(info) as f:
                    shape, _, dtype, start = _array_header(f, path, info.filename)
                    if dtype.hasobject:
                        raise UnreadableFileError(f"{path}: {info.filename} holds Python objects; only plain "
                                                  "arrays are read from .npz files")
                    if _data_bytes(shape, dtype) > info.file_size - start:
                        raise UnreadableFileError(f"{path}: {info.filename} claims {shape} {dtype}, more than it "
                                                  "holds")
                    f.seek(0)  # only the header was inflated so far
                    out[info.filename[:-4]] = np.lib.format.read_array(f, allow_pickle=False)
            return out
    except UnreadableFileError:
        raise
    except (zipfile.BadZipFile, EOFError, ValueError, OSError, zlib.error) as e:
        raise UnreadableFileError(f"{path}: not a readable .npz archive ({type(e).__name__}: {e})") from None
