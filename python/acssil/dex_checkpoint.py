"""Reads the DEX code's checkpoints (``exp_local/<task>/<AGENT>/d100/s<seed>/model/weights_ep<N>.pth``,
written by its ``rl_trainer.py`` with ``torch.save``) without torch, and turns the actor and
its normalisers into our ``policy.safetensors``.

A checkpoint is torch's zip format: ``<name>/data.pkl`` pickles a dict (``episode``,
``global_step``, ``state_dict``, ``o_norm``, ``g_norm``, ``score``) whose tensors are kept in
``<name>/data/<key>`` files; ``o_norm`` and ``g_norm`` are pickled instances of the DEX code's
``Normalizer`` (numpy ``mean`` and ``std``). The unpickler below builds numpy arrays in place of
tensors and plain records in place of the DEX code's classes, and refuses any other class, so a
checkpoint cannot run code when it is read.
"""

import io
import pickle
import zipfile

import numpy as np

# torch's legacy typed storages, by the dtype they hold.
_STORAGES = {
    "FloatStorage": np.float32, "DoubleStorage": np.float64, "HalfStorage": np.float16,
    "LongStorage": np.int64, "IntStorage": np.int32, "ShortStorage": np.int16, "CharStorage": np.int8,
    "ByteStorage": np.uint8, "BoolStorage": np.bool_,
}
# What a checkpoint may name besides tensors: containers, numpy's arrays and scalars.
_ALLOWED = {
    ("collections", "OrderedDict"), ("builtins", "set"), ("builtins", "frozenset"),
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("_codecs", "encode"),  # how protocol-2 pickles carry the bytes of a numpy array
}


class DexCheckpointError(ValueError):
    """A file that is not a DEX-code checkpoint this reader understands."""


class Record:
    """Stands in for a pickled instance of the DEX code's classes (its ``Normalizer``): keeps the
    attributes, runs nothing."""

    def __init__(self, *args, **kwargs):
        pass

    def __setstate__(self, state):
        if isinstance(state, dict):
            self.__dict__.update(state)


def _dtype_class(name):
    class Storage:  # the persistent id carries the class; only its dtype is needed
        dtype = _STORAGES[name]

    return Storage


def _rebuild_tensor(storage, offset, size, stride, *_):
    data, dtype = storage
    item = np.dtype(dtype).itemsize
    if not size:
        return np.array(data[offset], dtype=dtype)
    end = offset + 1 + sum((s - 1) * st for s, st in zip(size, stride))
    if end > len(data) or offset < 0:
        raise DexCheckpointError(f"a tensor of shape {tuple(size)} runs past its storage")
    base = data[offset:]
    return np.lib.stride_tricks.as_strided(base, shape=tuple(size), strides=tuple(s * item for s in stride)).copy()


def _rebuild_parameter(data, *_):
    return data


class _Unpickler(pickle.Unpickler):
    def __init__(self, file, archive, prefix):
        super().__init__(file)
        self._archive, self._prefix = archive, prefix

    def find_class(self, module, name):
        if module == "torch._utils" and name in ("_rebuild_tensor_v2", "_rebuild_tensor"):
            return _rebuild_tensor
        if module == "torch._utils" and name == "_rebuild_parameter":
            return _rebuild_parameter
        if module == "torch" and name in _STORAGES:
            return _dtype_class(name)
        if module == "dex" or module.startswith("dex."):
            return Record
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        raise DexCheckpointError(f"the checkpoint names {module}.{name}, which a DEX-code checkpoint does not")

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and len(pid) >= 5 and pid[0] == "storage"):
            raise DexCheckpointError(f"unknown persistent id {pid!r}")
        storage_type, key, numel = pid[1], pid[2], pid[4]
        dtype = getattr(storage_type, "dtype", None)
        if dtype is None:
            raise DexCheckpointError(f"storage {key} has no known dtype")
        try:
            raw = self._archive.read(f"{self._prefix}data/{key}")
        except KeyError:
            raise DexCheckpointError(f"storage {key} is missing from the archive") from None
        data = np.frombuffer(raw, dtype=np.dtype(dtype).newbyteorder("<"))
        if len(data) < numel:
            raise DexCheckpointError(f"storage {key} holds {len(data)} values, expected {numel}")
        return (data, dtype)


def load(path):
    """The checkpoint's dict, with numpy arrays for tensors."""
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as e:
        raise DexCheckpointError(f"{path}: not a torch checkpoint (zip): {e}") from None
    with archive:
        pkl = [n for n in archive.namelist() if n.endswith("data.pkl")]
        if len(pkl) != 1:
            raise DexCheckpointError(f"{path}: expected one data.pkl in the archive, found {len(pkl)}")
        prefix = pkl[0][: -len("data.pkl")]
        try:
            return _Unpickler(io.BytesIO(archive.read(pkl[0])), archive, prefix).load()
        except DexCheckpointError:
            raise
        except Exception as e:  # a corrupt pickle raises anything
            raise DexCheckpointError(f"{path}: unreadable checkpoint: {type(e).__name__}: {e}") from None


def actor_and_normalisers(ckpt):
    """(layers [(W [out, in], b [out])...], obs mean, obs std, goal mean, goal std, steps) of a
    DEX-code checkpoint: its ``actor.trunk.mlp.{0,2,4,...}`` Linear layers (ReLU between, tanh
    after the last: ``DeterministicActor``) and ``o_norm`` / ``g_norm``."""
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt:
        raise DexCheckpointError("not a DEX-code checkpoint: no state_dict")
    sd = ckpt["state_dict"]
    idx = sorted({int(k.split(".")[3]) for k in sd if k.startswith("actor.trunk.mlp.") and k.endswith(".weight")})
    if not idx:
        raise DexCheckpointError("the checkpoint has no actor.trunk.mlp layers (a stochastic or other actor?)")
    layers = []
    for i in idx:
        w, b = sd.get(f"actor.trunk.mlp.{i}.weight"), sd.get(f"actor.trunk.mlp.{i}.bias")
        if w is None or b is None or w.ndim != 2 or b.shape != (w.shape[0],):
            raise DexCheckpointError(f"actor layer {i} is not a Linear layer")
        layers.append((np.asarray(w, np.float32), np.asarray(b, np.float32)))
    for (w0, _), (w1, _) in zip(layers, layers[1:]):
        if w1.shape[1] != w0.shape[0]:
            raise DexCheckpointError(f"actor layers do not chain: {w0.shape} then {w1.shape}")
    norms = []
    for key in ("o_norm", "g_norm"):
        n = ckpt.get(key)
        mean, std = getattr(n, "mean", None), getattr(n, "std", None)
        if mean is None or std is None:
            raise DexCheckpointError(f"the checkpoint's {key} has no mean and std")
        norms += [np.asarray(mean, np.float32).ravel(), np.asarray(std, np.float32).ravel()]
    steps = int(ckpt.get("global_step", 0) or 0)
    return layers, norms[0], norms[1], norms[2], norms[3], steps
