"""Checkpoint files: the one writer and the one reader of ``checkpoint.pt`` and ``checkpoints/iter_*.pt``
(docs/architecture.md, "File formats").

A checkpoint is ``torch.save`` of plain data: dicts (``OrderedDict`` too), lists, tuples, str, int,
float, bool, None and tensors. numpy arrays and scalars are stored as tensors inside a one-key tag,
``{"__ndarray__": tensor}`` / ``{"__npscalar__": tensor}`` (the same dtype, shape and bits), and come
back as numpy. The first key is ``format_version`` (:data:`FORMAT_VERSION`). :func:`load_checkpoint`
reads with ``torch.load(weights_only=True)``, whose unpickler builds only those types and refuses every
other object, so loading a file someone sent runs no code from it. :func:`write_checkpoint` refuses to
write anything else, so every checkpoint it writes loads that way.

:func:`load_checkpoint` returns what the file holds. A checkpoint is used through :func:`migrate`
(:func:`urbannav_cli.agents.policy.read_checkpoint`), which returns the content of any checkpoint
of format 2, whichever release trained it, in the shape this code writes, so readers use plain keys.

Checkpoints written before format 2 pickled numpy objects, which that loader refuses (as it refuses
a crafted payload): such a file gets a one-line error saying how to convert it,
:func:`convert_checkpoint` (``urbannav data convert-checkpoint``), which unpickles it, so only for
files one trusts.
"""

from __future__ import annotations

import pickle
import pickletools
import warnings
import zipfile
from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch

from ..common.atomic import atomic_file
from ..common.config import NEUTRAL_NEW_KEYS
from ..common.errors import fail
from ..common.variants import flow_input

FORMAT_VERSION = 2  # 1 (never stored): the pickles before, numpy arrays as pickled numpy objects
NDARRAY, NPSCALAR = "__ndarray__", "__npscalar__"
CONVERT_COMMAND = "urbannav data convert-checkpoint"
_SAFE_TORCH = (2, 6)  # torch.load(weights_only=True) could run code before 2.6 (CVE-2025-32434)
# What agents.lstm.encoder_dim was before it was a config key (the defaults.yaml value then and now):
# the LSTM checkpoints trained before it (results/default/train/lstm_s0 as first committed) were built with it.
LSTM_ENCODER_DIM_BEFORE_KEY = 64


class CheckpointContentError(TypeError):
    """A value :func:`encode` cannot store in a checkpoint (the message names where it sits)."""


def encode(value, where: str = "checkpoint"):
    """``value`` with every numpy array and scalar replaced by its tag (see the module docstring);
    :class:`CheckpointContentError` for anything a ``weights_only`` load would refuse."""
    if isinstance(value, torch.Tensor):
        if type(value) not in (torch.Tensor, torch.nn.Parameter):
            raise CheckpointContentError(f"{where}: a {type(value).__name__} (only plain tensors are stored)")
        return value
    if isinstance(value, np.ndarray | np.generic):
        array = np.asarray(value)
        if array.dtype.kind not in "biufc":
            raise CheckpointContentError(f"{where}: a numpy array of dtype {array.dtype} (numbers and bools only)")
        tensor = torch.from_numpy(np.array(array, dtype=array.dtype.newbyteorder("="), order="C"))
        return {NPSCALAR if isinstance(value, np.generic) else NDARRAY: tensor}
    if value is None or type(value) in (str, int, float, bool):
        return value
    if type(value) in (list, tuple):
        return type(value)(encode(item, f"{where}[{i}]") for i, item in enumerate(value))
    if type(value) in (dict, OrderedDict):
        out = type(value)()
        for key, item in value.items():
            if key in (NDARRAY, NPSCALAR) or not (key is None or type(key) in (str, int, float, bool)):
                raise CheckpointContentError(f"{where}: key {key!r} cannot be stored")
            out[key] = encode(item, f"{where}.{key}")
        if hasattr(value, "_metadata"):  # a module state_dict's version info (load_state_dict reads it)
            out._metadata = encode(value._metadata, f"{where}._metadata")
        return out
    raise CheckpointContentError(f"{where}: a {type(value).__module__}.{type(value).__name__} "
                                 f"(checkpoints hold plain containers, numbers, strings, tensors and numpy arrays)")


def decode(value):
    """The inverse of :func:`encode`: tags back to numpy arrays and scalars of their dtype."""
    if type(value) in (dict, OrderedDict):
        if len(value) == 1 and isinstance(next(iter(value.values())), torch.Tensor):
            key, tensor = next(iter(value.items()))
            if key == NDARRAY:
                return tensor.numpy()
            if key == NPSCALAR:
                return tensor.numpy()[()]
        out = type(value)((key, decode(item)) for key, item in value.items())
        if hasattr(value, "_metadata"):
            out._metadata = value._metadata
        return out
    if type(value) in (list, tuple):
        return type(value)(decode(item) for item in value)
    return value


def write_checkpoint(path: str | Path, payload: dict) -> Path:
    """Write ``payload`` (a dict) to ``path`` atomically in format :data:`FORMAT_VERSION`."""
    content = {"format_version": FORMAT_VERSION, **{k: v for k, v in payload.items() if k != "format_version"}}
    encoded = encode(content)
    path = Path(path)
    with atomic_file(path) as tmp:
        save_encoded(encoded, tmp)
    return path


def pickle_globals(path: Path, limit: int = 3) -> list[str]:
    """Up to ``limit`` names (``module.name``) beyond torch's own and ``OrderedDict`` that the pickle in
    ``path`` (a torch zip or a bare pickle) would import to load, those an old checkpoint does not import
    (numpy's) first: read with :mod:`pickletools`, which parses opcodes and runs nothing. Best effort,
    for error messages: [] when the file cannot be parsed."""
    try:
        if zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as zf:
                data = zf.read(next(n for n in zf.namelist() if n.endswith("data.pkl")))
        else:
            data = path.read_bytes()
        found, strings, memo, last = [], [], {}, None
        for op, arg, _ in pickletools.genops(data):
            name = None
            if op.name in ("SHORT_BINUNICODE", "BINUNICODE", "BINUNICODE8", "UNICODE"):
                strings.append(arg)
            elif op.name in ("BINPUT", "LONG_BINPUT", "PUT", "MEMOIZE"):
                memo[len(memo) if op.name == "MEMOIZE" else arg] = last
            elif op.name in ("BINGET", "LONG_BINGET", "GET") and isinstance(memo.get(arg), str):
                strings.append(memo[arg])
            elif op.name == "GLOBAL":
                name = str(arg).replace(" ", ".")
            elif op.name == "STACK_GLOBAL" and len(strings) >= 2:
                name = f"{strings[-2]}.{strings[-1]}"
            if op.name not in ("BINPUT", "LONG_BINPUT", "PUT", "MEMOIZE"):
                last = strings[-1] if strings and op.name in ("SHORT_BINUNICODE", "BINUNICODE", "BINUNICODE8",
                                                              "UNICODE", "BINGET", "LONG_BINGET", "GET") else None
            if name is None or name.startswith("torch.") or name == "collections.OrderedDict" or name in found:
                continue
            found.append(name)
        usual = ("numpy.", "_codecs.")  # what a checkpoint written before format 2 imports: name the rest first
        return sorted(found, key=lambda n: n.startswith(usual))[:limit]
    except Exception:  # noqa: BLE001 - a diagnostic only: an unparsable file is reported without names
        return []


def _is_pickle(path: Path) -> bool:
    """A torch zip archive with a pickle inside, or a bare pickle of protocol 2 or later."""
    try:
        if zipfile.is_zipfile(path):
            return True
        with open(path, "rb") as f:
            return f.read(1) == b"\x80"
    except OSError:
        return False


def _check_torch() -> None:
    version = tuple(int(part) for part in torch.__version__.split("+")[0].split(".")[:2])
    if version < _SAFE_TORCH:
        fail(f"torch {torch.__version__}: its weights_only loader can run code from a crafted file (CVE-2025-32434); "
             f"install torch >= {_SAFE_TORCH[0]}.{_SAFE_TORCH[1]} to read checkpoints")


def load_checkpoint(path: str | Path) -> dict:
    """The checkpoint in ``path`` (numpy tags decoded), loaded so that no code in the file runs;
    a one-line error naming the file when it is missing, unreadable, in the old pickled format (how
    to convert it), or not an urbannav checkpoint."""
    path = Path(path)
    if not path.is_file():
        fail(f"{path}: checkpoint not found")
    _check_torch()
    try:
        with warnings.catch_warnings():  # torch warns about pickle protocols it reads anyway
            warnings.simplefilter("ignore")
            data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        if not _is_pickle(path):
            fail(f"{path}: not a readable checkpoint (neither a torch archive nor a pickle)")
        names = pickle_globals(path)
        fail(f"{path}: refused unread: its pickle imports {', '.join(names) if names else 'objects'}, and loading "
             f"it would run them (checkpoints written before format_version {FORMAT_VERSION} pickle numpy objects: "
             f"if you trust where the file came from, convert it once with `{CONVERT_COMMAND} {path}`)")
    except Exception as exc:  # noqa: BLE001 - a truncated archive, a foreign file: bad input
        message = str(exc).splitlines()[0][:200] if str(exc) else ""
        fail(f"{path}: not a readable checkpoint ({type(exc).__name__}: {message})")
    if not isinstance(data, dict):
        fail(f"{path}: not an urbannav checkpoint (a {type(data).__name__})")
    version = data.get("format_version")
    if version != FORMAT_VERSION:
        if isinstance(version, int) and not isinstance(version, bool) and version > FORMAT_VERSION:
            fail(f"{path}: checkpoint format_version {version} is newer than this urbannav reads "
                 f"({FORMAT_VERSION}); upgrade urbannav")
        fail(f"{path}: not an urbannav checkpoint (format_version {version!r}, expected {FORMAT_VERSION})")
    return decode(data)


def _with_default(tree: dict, keys: tuple[str, ...], value) -> dict:
    """``tree`` with ``value`` at the nested key path ``keys`` where that key is absent: a copy along the
    path when it is added, ``tree`` itself when the key is there or a level above it is not a dict."""
    head, *rest = keys
    if not rest:
        return tree if head in tree else {**tree, head: value}
    sub = tree.get(head)
    if not isinstance(sub, dict):
        return tree
    new = _with_default(sub, tuple(rest), value)
    return tree if new is sub else {**tree, head: new}


def migrate(content: dict) -> dict:
    """The content of a format-2 checkpoint (:func:`load_checkpoint`) in the shape ``train`` writes now.

    Format 2 spans several releases, told apart by the keys they wrote (the format only fixes the
    encoding); what an older one lacks is filled with the value it was trained with:

    - ``arch``: before the variant registry the variant name was the network family;
    - ``flow_input``: before ``agents.flow_gtrxl.flow_input``, ``simulated`` (what they trained on);
    - ``model_cfg.agents.lstm.encoder_dim``: :data:`LSTM_ENCODER_DIM_BEFORE_KEY`;
    - ``model_cfg.agents.ppo.thrust_init``: its neutral value (:data:`urbannav_cli.common.config.NEUTRAL_NEW_KEYS`,
      the mean head's initial bias, which the saved weights replace).

    A checkpoint that has them all is returned as it is (the same object); nothing is changed in place.
    Keys a checkpoint lacks and no older release left out stay absent (the caller names them)."""
    out = content
    if "arch" not in out and "variant" in out:
        out = {**out, "arch": out["variant"]}
    model_cfg = out.get("model_cfg")
    if isinstance(model_cfg, dict) and isinstance(model_cfg.get("agents"), dict):
        if "flow_input" not in out:
            out = {**out, "flow_input": flow_input(model_cfg["agents"])}
        model_cfg = _with_default(model_cfg, ("agents", "lstm", "encoder_dim"), LSTM_ENCODER_DIM_BEFORE_KEY)
        thrust = ("agents", "ppo", "thrust_init")
        model_cfg = _with_default(model_cfg, thrust, NEUTRAL_NEW_KEYS[thrust])
        if model_cfg is not out["model_cfg"]:
            out = {**out, "model_cfg": model_cfg}
    return out


def old_checkpoint(path: Path) -> dict | None:
    """For the conversion (``urbannav data convert-checkpoint``): the content of the pre-format-2
    checkpoint in ``path``, encoded for format :data:`FORMAT_VERSION` (:func:`encode`), or None when the
    file already is in that format. **Unpickles the file**: for files one trusts only."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            current = torch.load(path, map_location="cpu", weights_only=True)
        if isinstance(current, dict) and current.get("format_version") == FORMAT_VERSION:
            return None
    except Exception:  # noqa: BLE001 - anything but the new format is read the old way below
        pass
    try:
        data = torch.load(path, map_location="cpu", weights_only=False)  # the trusted, old way
    except Exception as exc:  # noqa: BLE001 - any unpickling failure is bad input
        fail(f"{path}: not a readable checkpoint ({type(exc).__name__}: {str(exc).splitlines()[0][:200]})")
    if not isinstance(data, dict) or "variant" not in data:
        fail(f"{path}: not an urbannav checkpoint (no 'variant'); not converted")
    try:
        return encode({"format_version": FORMAT_VERSION, **data})
    except CheckpointContentError as exc:
        fail(f"{path}: cannot be converted ({exc})")


def save_encoded(encoded: dict, tmp: Path) -> None:
    """``torch.save`` an :func:`encode`-d checkpoint to ``tmp``, a temporary sibling of the checkpoint
    (:func:`urbannav_cli.common.atomic.tmp_sibling`: torch names the archive inside after the file, so
    writing through that name gives the bytes :func:`write_checkpoint` gives)."""
    torch.save(encoded, tmp)
