"""torchvision ResNet-18 weights -> Flax variables, and the weight-file converter CLI.

Nothing is downloaded: the user supplies torchvision's ImageNet file (``resnet18-f37072fd.pth``)
or a copy already converted to ``.npz`` / ``.safetensors``. Reading ``.pth`` needs torch; the two
other formats need only numpy (``.safetensors`` is read and written by the small reader/writer
below: 8-byte little-endian header length, JSON header, raw little-endian buffers).

On disk all three formats hold torchvision's *state dict* (keys such as ``layer1.0.conv1.weight``,
float32 after conversion); :func:`torchvision_to_flax` maps it to the Flax layout of
:class:`rgbs_jax.models.resnet.ResNet18`:

  ``conv*.weight`` / ``downsample.0.weight`` (O, I, kh, kw)  -> ``kernel`` (kh, kw, I, O)
  ``bn*.weight, bias`` / ``downsample.1.*``               -> ``params``: ``scale``, ``bias``
  ``bn*.running_mean, running_var``                       -> ``batch_stats``: ``mean``, ``var``

``fc.*`` and ``num_batches_tracked`` are dropped (the trunk has no fc; eps is fixed at 1e-5).

CLI::

    python -m rgbs_jax.models.convert --in resnet18-f37072fd.pth --out resnet18.npz
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import struct
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from rgbs_jax.models.resnet import STAGES, count_params, zero_init_stem

log = logging.getLogger(__name__)

FORMATS = (".pth", ".pt", ".npz", ".safetensors")

# safetensors dtype tags <-> numpy (BF16 handled separately: numpy has no bfloat16).
_ST_DTYPES = {
    "F64": np.float64,
    "F32": np.float32,
    "F16": np.float16,
    "I64": np.int64,
    "I32": np.int32,
    "I16": np.int16,
    "I8": np.int8,
    "U64": np.uint64,
    "U32": np.uint32,
    "U16": np.uint16,
    "U8": np.uint8,
    "BOOL": np.bool_,
}
_NP_TO_ST = {np.dtype(v).newbyteorder("<"): k for k, v in _ST_DTYPES.items()}


# ----------------------------------------------------------------------------- safetensors


def save_safetensors(
    path: str | Path, tensors: Mapping[str, np.ndarray], metadata: Mapping[str, str] | None = None
) -> None:
    """Write ``{name: array}`` as a ``.safetensors`` file (little-endian, C order)."""
    header: dict[str, Any] = {}
    if metadata:
        header["__metadata__"] = {str(k): str(v) for k, v in metadata.items()}
    buffers, offset = [], 0
    for name in sorted(tensors):
        a = np.asarray(tensors[name], order="C")  # (ascontiguousarray would make 0-d arrays 1-d)
        a = a.astype(a.dtype.newbyteorder("<"), copy=False)
        tag = _NP_TO_ST.get(a.dtype)
        if tag is None:
            raise TypeError(f"tensor {name!r}: dtype {a.dtype} is not storable in safetensors")
        raw = a.tobytes()
        header[name] = {"dtype": tag, "shape": list(a.shape), "data_offsets": [offset, offset + len(raw)]}
        buffers.append(raw)
        offset += len(raw)
    hb = json.dumps(header, separators=(",", ":")).encode("utf-8")
    hb += b" " * (-len(hb) % 8)  # the format pads the header with spaces to 8-byte alignment
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(hb)))
        f.write(hb)
        for raw in buffers:
            f.write(raw)


def load_safetensors(path: str | Path) -> dict[str, np.ndarray]:
    """Read a ``.safetensors`` file into ``{name: np.ndarray}`` (BF16 is widened to float32)."""
    data = Path(path).read_bytes()
    if len(data) < 8:
        raise ValueError(f"{path}: too short for a safetensors file ({len(data)} bytes)")
    (n,) = struct.unpack("<Q", data[:8])
    if 8 + n > len(data):
        raise ValueError(f"{path}: header length {n} exceeds file size {len(data)}")
    try:
        header = json.loads(data[8 : 8 + n].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: malformed safetensors header: {e}") from None
    body = memoryview(data)[8 + n :]
    out = {}
    for name, info in header.items():
        if name == "__metadata__":
            continue
        tag, shape, (b, e) = info["dtype"], tuple(info["shape"]), info["data_offsets"]
        if not 0 <= b <= e <= len(body):
            raise ValueError(f"{path}: tensor {name!r} has data_offsets {[b, e]} outside the buffer")
        raw = body[b:e]
        if tag == "BF16":
            u = np.frombuffer(raw, dtype="<u2").astype(np.uint32) << 16
            arr = u.view(np.float32)
        elif tag in _ST_DTYPES:
            arr = np.frombuffer(raw, dtype=np.dtype(_ST_DTYPES[tag]).newbyteorder("<"))
        else:
            raise ValueError(f"{path}: tensor {name!r} has unsupported dtype {tag!r}")
        if arr.size != int(np.prod(shape)):
            raise ValueError(f"{path}: tensor {name!r}: {arr.size} values for shape {shape}")
        out[name] = arr.reshape(shape).copy()
    return out


def _file_sha256_hex(path: str | Path) -> str:
    """sha256 of a file's bytes (hex), read in 4 MiB blocks."""
    import hashlib  # pylint: disable=import-outside-toplevel

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


# ----------------------------------------------------------------------------- state dicts


def load_state_dict(path: str | Path) -> dict[str, np.ndarray]:
    """Read a torchvision state dict from ``.pth``/``.pt`` (needs torch), ``.npz`` or ``.safetensors``.

    Returns ``{torch key: float32 np.ndarray}`` (integer buffers such as ``num_batches_tracked``
    are kept as they are).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights file not found: {path}")
    suffix = path.suffix.lower()
    if suffix in (".pth", ".pt"):
        try:
            import torch  # optional: only this format needs it
        except ImportError:
            raise ImportError(
                f"reading {path} needs torch; convert it once where torch is installed with "
                f"`python -m rgbs_jax.models.convert --in {path.name} --out {path.stem}.npz`"
            ) from None
        obj = torch.load(path, map_location="cpu", weights_only=True)
        for key in ("state_dict", "model"):
            if isinstance(obj, dict) and key in obj and isinstance(obj[key], dict):
                obj = obj[key]
        sd = {k: v.detach().cpu() for k, v in obj.items()}
        sd = {k: (v.float() if v.is_floating_point() else v).numpy() for k, v in sd.items()}
    elif suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            sd = {k: z[k] for k in z.files}
    elif suffix == ".safetensors":
        sd = load_safetensors(path)
    else:
        raise ValueError(f"unsupported weights format {suffix!r} for {path}; expected one of {FORMATS}")
    return {k: (v.astype(np.float32) if np.issubdtype(v.dtype, np.floating) else v) for k, v in sd.items()}


def save_state_dict(path: str | Path, sd: Mapping[str, np.ndarray]) -> None:
    """Write a state dict as ``.npz`` or ``.safetensors`` (by suffix)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npz":
        np.savez(path, **{k: np.asarray(v) for k, v in sd.items()})
    elif suffix == ".safetensors":
        save_safetensors(path, sd)
    else:
        raise ValueError(f"output format must be .npz or .safetensors, got {suffix!r} ({path})")


_BLOCK = re.compile(r"^layer([1-4])\.([01])\.(conv1|conv2|bn1|bn2|downsample\.0|downsample\.1)\.(\w+)$")
_STEM = re.compile(r"^(conv1|bn1)\.(\w+)$")
_BN_LEAF = {
    "weight": ("params", "scale"),
    "bias": ("params", "bias"),
    "running_mean": ("batch_stats", "mean"),
    "running_var": ("batch_stats", "var"),
}


def torchvision_to_flax(sd: Mapping[str, np.ndarray]) -> dict[str, dict]:
    """Map a torchvision ResNet-18 state dict to ``ResNet18`` variables.

    Args:
      sd: ``{torch key: array}``; may hold only a prefix of the network (e.g. stem and layer1),
        in which case only those modules are returned (use with ``ResNet18(...)(x, stop_at=...)``).

    Returns:
      ``{"params": {...}, "batch_stats": {...}}`` of float32 jnp arrays, HWIO kernels.

    Raises:
      ValueError: a key that is not part of torchvision's resnet18 (other than ``fc.*`` and
        ``num_batches_tracked``), or a conv weight that is not 4-D.
    """
    out: dict[str, dict] = {"params": {}, "batch_stats": {}}
    for key, value in sd.items():
        if key.startswith("fc.") or key.endswith("num_batches_tracked"):
            continue
        m = _STEM.match(key)
        if m:
            module, leaf = m.groups()
            path = [module]
        else:
            m = _BLOCK.match(key)
            if not m:
                raise ValueError(f"state dict key {key!r} is not a torchvision resnet18 key")
            layer, block, module, leaf = m.groups()
            module = {"downsample.0": "downsample_conv", "downsample.1": "downsample_bn"}.get(module, module)
            path = [f"layer{layer}_{block}", module]
        v = np.asarray(value, np.float32)
        if "conv" in path[-1]:
            if leaf != "weight" or v.ndim != 4:
                raise ValueError(f"{key}: expected a 4-D conv weight (O, I, kh, kw), got {leaf} {v.shape}")
            col, name, v = "params", "kernel", v.transpose(2, 3, 1, 0)  # OIHW -> HWIO
        else:
            if leaf not in _BN_LEAF:
                raise ValueError(f"{key}: unknown BatchNorm entry {leaf!r}")
            col, name = _BN_LEAF[leaf]
        node = out[col]
        for p in path:
            node = node.setdefault(p, {})
        node[name] = jnp.asarray(v)
    return out


def flax_to_torchvision(variables: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """The inverse of :func:`torchvision_to_flax`: ``ResNet18`` variables -> a torchvision
    resnet18 state dict (``layer1.0.conv1.weight`` ..., OIHW kernels, float32 numpy).

    ``variables``: ``{"params": ..., "batch_stats": ...}`` of one trunk (a GroupNorm trunk has no
    ``batch_stats``; its norm layers give ``weight``/``bias`` only). A 4-channel stem is refused
    (torchvision's takes 3).
    """
    inv_bn = {v: k for k, v in _BN_LEAF.items()}
    sd: dict[str, np.ndarray] = {}

    def torch_module(path: tuple[str, ...]) -> str:
        if len(path) == 1:
            return path[0]
        m = re.match(r"^layer([1-4])_([01])$", path[0])
        if len(path) != 2 or not m:
            raise ValueError(f"trunk entry {'/'.join(path)!r} is not part of a ResNet-18")
        module = {"downsample_conv": "downsample.0", "downsample_bn": "downsample.1"}.get(path[1], path[1])
        return f"layer{m.group(1)}.{m.group(2)}.{module}"

    def walk(col: str, node: Mapping, path: tuple[str, ...]) -> None:
        for k, v in node.items():
            if isinstance(v, Mapping):
                walk(col, v, path + (k,))
                continue
            a = np.asarray(v, np.float32)
            base = torch_module(path)
            if k == "kernel":
                if a.ndim != 4:
                    raise ValueError(f"{'/'.join(path)}/kernel: expected HWIO, got shape {a.shape}")
                if path == ("conv1",) and a.shape[2] != 3:
                    raise ValueError(
                        f"conv1/kernel takes {a.shape[2]} input channels; torchvision's "
                        f"resnet18 stem takes 3 (convert the RGB trunk, not an RGB-S one)"
                    )
                sd[f"{base}.weight"] = a.transpose(3, 2, 0, 1)  # HWIO -> OIHW
            elif (col, k) in inv_bn:
                sd[f"{base}.{inv_bn[(col, k)]}"] = a
            else:
                raise ValueError(f"trunk entry {col}:{'/'.join(path + (k,))} has no torchvision counterpart")

    for col, tree in variables.items():
        walk(col, tree, ())
    return sd


def load_torchvision_resnet18(path: str | Path) -> dict[str, dict]:
    """Load torchvision ResNet-18 weights (``.pth``/``.npz``/``.safetensors``) as Flax variables.

    Returns ``{"params", "batch_stats"}`` for ``ResNet18(in_channels=3, norm="batch")``; the full
    file gives 11,176,512 parameters (fc dropped).
    """
    return torchvision_to_flax(load_state_dict(path))


# ----------------------------------------------------------------------------- grafting


def _graft_tree(target: Any, source: Any, where: str) -> Any:
    if isinstance(target, Mapping):
        if not isinstance(source, Mapping) or set(source) != set(target):
            got = sorted(source) if isinstance(source, Mapping) else type(source).__name__
            raise ValueError(f"{where}: pretrained entries {got} do not match the model's {sorted(target)}")
        return {k: _graft_tree(target[k], source[k], f"{where}/{k}") for k in target}
    src = jnp.asarray(source, jnp.float32)
    if src.shape != target.shape:
        # The stem of an RGB-S trunk takes 4 channels: RGB from the file, saliency zero.
        if src.ndim == 4 and src.shape[2] == 3 and target.shape[:2] + target.shape[3:] == src.shape[:2] + src.shape[3:]:
            return zero_init_stem(src, target.shape[2] - 3).astype(target.dtype)
        raise ValueError(f"{where}: pretrained shape {src.shape} != model shape {target.shape}")
    return src.astype(target.dtype)


def graft_resnet18(
    variables: Mapping[str, Any], trunk: Mapping[str, Any], module_name: str = "trunk"
) -> tuple[dict, int]:
    """Replace every ResNet-18 trunk (a sub-tree named ``module_name``) in ``variables`` by ``trunk``.

    Each 4-channel stem receives the pretrained RGB kernel and an exactly zero saliency slice
    (:func:`zero_init_stem`). Trunks with GroupNorm cannot take BatchNorm weights: their
    ``params`` entries would not match and a ValueError names the first mismatch.

    Args:
      variables: a model's variables, e.g. ``{"params": ..., "batch_stats": ...}``.
      trunk: output of :func:`load_torchvision_resnet18`.

    Returns:
      (new variables as plain dicts, number of trunks replaced).
    """
    count = 0

    def walk(node: Any, col: str, where: str) -> Any:
        nonlocal count
        if not isinstance(node, Mapping):
            return node
        new = {}
        for k, v in node.items():
            if k == module_name and isinstance(v, Mapping):
                if col not in trunk:
                    raise ValueError(f"pretrained weights have no {col!r} collection (model has one at {where}/{k})")
                # A trunk cut at an earlier stage (FusionConfig.last_stage) takes the weights of
                # the stages it has; those of the stages after its last one are not used.
                last = max(
                    (STAGES.index(n.split("_")[0]) for n in v if n.split("_")[0] in STAGES), default=len(STAGES) - 1
                )
                after = STAGES[last + 1 :]
                src = {n: w for n, w in trunk[col].items() if n.split("_")[0] not in after}
                new[k] = _graft_tree(v, src, f"{col}:{where}/{k}")
                if col == "params":
                    count += 1
            else:
                new[k] = walk(v, col, f"{where}/{k}")
        return new

    out = {col: walk(tree, col, "") for col, tree in variables.items()}
    return out, count


# ----------------------------------------------------------------------------- CLI


def main(argv: list[str] | None = None) -> int:
    """Convert a weights file between ``.pth``/``.npz``/``.safetensors`` (torch state-dict keys)."""
    ap = argparse.ArgumentParser(
        prog="python -m rgbs_jax.models.convert",
        description="Convert torchvision ResNet-18 weights (.pth/.npz/.safetensors) to .npz or "
        ".safetensors readable without torch; checks that they map onto the Flax ResNet-18.",
    )
    ap.add_argument("--in", dest="src", required=True, help="input file (.pth needs torch)")
    ap.add_argument("--out", dest="dst", required=True, help="output file (.npz or .safetensors)")
    args = ap.parse_args(argv)
    if Path(args.dst).suffix.lower() not in (".npz", ".safetensors"):
        ap.error(f"--out must end in .npz or .safetensors, got {args.dst!r}")
    sd = load_state_dict(args.src)
    variables = torchvision_to_flax(sd)  # fails loudly on a file that is not a resnet18
    save_state_dict(args.dst, sd)
    print(
        f"wrote {args.dst}: {len(sd)} tensors, trunk params {count_params(variables['params']):,} "
        f"(torchvision resnet18 without fc: 11,176,512)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
