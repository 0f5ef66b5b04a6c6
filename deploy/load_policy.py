#!/usr/bin/env python3
"""Load an erher policy export with numpy alone and run its actor.

An export directory holds ``policy.safetensors`` and ``policy.json`` (written by
``erher_common::export::write_policy``). This script parses the safetensors file itself (an
8-byte little-endian header length, a JSON header, then the raw tensor bytes), so it needs only
the standard library and numpy, not the ``safetensors`` package.

The forward pass (see ``policy.json``: ``activation``, ``input``)::

    x = [clip((clip(o, ±clip_obs) - obs_mean) / obs_std, ±norm_clip),
         clip((clip(g, ±clip_obs) - goal_mean) / goal_std, ±norm_clip)]
    h = relu(W_i x + b_i)            for every hidden layer i
    u = max_u * tanh(W_last h + b_last)

``o`` is the gymnasium-robotics ``observation`` and ``g`` the ``desired_goal``; the layouts of
both are listed in ``policy.json`` (``observation_layout``, ``goal_layout``).

Use as a module::

    from load_policy import load_policy
    pi = load_policy("runs/r1/policy")
    u = pi.act(obs["observation"], obs["desired_goal"])   # shape (act_dim,) or (n, act_dim)

or from the shell, reading ``{"obs": [[...], ...], "goal": [[...], ...]}`` on stdin and printing
``{"actions": [[...], ...]}``::

    python3 deploy/load_policy.py DIR --act < inputs.json
    python3 deploy/load_policy.py DIR            # prints a summary of the export
"""

import json
import zlib
import os
import struct
import sys

import numpy as np

FORMAT = "erher-policy"
FORMAT_VERSION = 2
_DTYPES = {"F32": np.float32, "F64": np.float64, "F16": np.float16}


def read_safetensors(path):
    """Returns ({name: np.ndarray}, metadata dict) of a safetensors file."""
    with open(path, "rb") as f:
        data = f.read()
    if len(data) < 8:
        raise ValueError(f"{path}: too short for a safetensors file")
    (n,) = struct.unpack("<Q", data[:8])
    if 8 + n > len(data):
        raise ValueError(f"{path}: header length {n} exceeds the file (truncated?)")
    header = json.loads(data[8 : 8 + n].decode("utf-8"))
    meta = header.pop("__metadata__", {}) or {}
    body = memoryview(data)[8 + n :]
    tensors = {}
    for name, info in header.items():
        dtype = _DTYPES.get(info["dtype"])
        if dtype is None:
            raise ValueError(f"{path}: tensor {name}: unsupported dtype {info['dtype']}")
        start, end = info["data_offsets"]
        if not 0 <= start <= end <= len(body):
            raise ValueError(f"{path}: tensor {name}: offsets {start}..{end} outside the data (truncated?)")
        arr = np.frombuffer(body[start:end], dtype=np.dtype(dtype).newbyteorder("<"))
        shape = tuple(info["shape"])
        if arr.size != int(np.prod(shape, dtype=np.int64)):
            raise ValueError(f"{path}: tensor {name}: {arr.size} values do not fill shape {shape}")
        tensors[name] = arr.reshape(shape).astype(np.float32)
    return tensors, meta


class Policy:
    """The deterministic actor of an export."""

    def __init__(self, meta, tensors):
        self.meta = meta
        self.max_u = np.float32(meta["max_u"])
        self.clip_obs = np.float32(meta["clip_obs"])
        self.norm_clip = np.float32(meta["norm_clip"])
        self.obs_mean, self.obs_std = tensors["obs_mean"], tensors["obs_std"]
        self.goal_mean, self.goal_std = tensors["goal_mean"], tensors["goal_std"]
        n_layers = len(meta["hidden"]) + 1
        self.layers = [(tensors[f"actor.l{i}.weight"], tensors[f"actor.l{i}.bias"]) for i in range(n_layers)]

    def _norm(self, v, mean, std):
        v = np.clip(np.asarray(v, dtype=np.float32), -self.clip_obs, self.clip_obs)
        return np.clip((v - mean) / std, -self.norm_clip, self.norm_clip)

    def act(self, o, g):
        """π(o, g) for one input (1-d arrays) or a batch (2-d arrays, one row per input)."""
        x = np.concatenate([self._norm(o, self.obs_mean, self.obs_std), self._norm(g, self.goal_mean, self.goal_std)], axis=-1)
        for i, (w, b) in enumerate(self.layers):
            x = x @ w.T + b
            x = self.max_u * np.tanh(x) if i == len(self.layers) - 1 else np.maximum(x, 0.0)
        return x


def load_policy(directory):
    """Loads and checks the export in ``directory`` (or in its ``policy/`` subdirectory)."""
    if not os.path.isfile(os.path.join(directory, "policy.safetensors")):
        sub = os.path.join(directory, "policy")
        if os.path.isfile(os.path.join(sub, "policy.safetensors")):
            directory = sub
    with open(os.path.join(directory, "policy.json"), encoding="utf-8") as f:
        meta = json.load(f)
    if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{directory}/policy.json: not {FORMAT} version {FORMAT_VERSION}")
    path = os.path.join(directory, "policy.safetensors")
    with open(path, "rb") as f:
        crc = "%08x" % (zlib.crc32(f.read()) & 0xFFFFFFFF)
    if crc != meta.get("tensors_crc32"):
        raise ValueError(f"{path}: CRC-32 {crc} does not match policy.json's tensors_crc32 {meta.get('tensors_crc32')}")
    tensors, st_meta = read_safetensors(path)
    if st_meta.get("policy_version") != str(meta["policy_version"]):
        raise ValueError(f"{directory}: policy.safetensors and policy.json are of different policy versions")
    sizes = [meta["obs_dim"] + meta["goal_dim"], *meta["hidden"], meta["act_dim"]]
    want = {}
    for i in range(len(sizes) - 1):
        want[f"actor.l{i}.weight"] = (sizes[i + 1], sizes[i])
        want[f"actor.l{i}.bias"] = (sizes[i + 1],)
    want.update(obs_mean=(meta["obs_dim"],), obs_std=(meta["obs_dim"],))
    want.update(goal_mean=(meta["goal_dim"],), goal_std=(meta["goal_dim"],))
    for name, shape in want.items():
        if name not in tensors:
            raise ValueError(f"{directory}/policy.safetensors: tensor {name} missing")
        if tensors[name].shape != shape:
            raise ValueError(f"{directory}/policy.safetensors: tensor {name} has shape {tensors[name].shape}, expected {shape}")
        if not np.all(np.isfinite(tensors[name])):
            raise ValueError(f"{directory}/policy.safetensors: tensor {name} has non-finite values")
    return Policy(meta, tensors)


def main(argv):
    if len(argv) < 2 or argv[1] in ("-h", "--help"):
        print(__doc__)
        return 0 if len(argv) >= 2 else 2
    pi = load_policy(argv[1])
    if "--act" in argv[2:]:
        inp = json.load(sys.stdin)
        u = pi.act(np.asarray(inp["obs"], dtype=np.float32), np.asarray(inp["goal"], dtype=np.float32))
        json.dump({"actions": np.asarray(u, dtype=np.float64).tolist()}, sys.stdout)
        print()
    else:
        m = pi.meta
        print(f"{m['gym_id']}: obs {m['obs_dim']} + goal {m['goal_dim']} -> act {m['act_dim']}, "
              f"hidden {m['hidden']}, max_u {m['max_u']}, policy_version {m['policy_version']}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
