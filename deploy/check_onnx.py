#!/usr/bin/env python3
"""Run an erher ``policy.onnx`` with onnxruntime: load and check it, act on inputs from a file.

Loading an exported policy in your own code (``pip install onnxruntime numpy``)::

    import numpy as np, onnxruntime as ort
    sess = ort.InferenceSession("runs/r1/policy/policy.onnx", providers=["CPUExecutionProvider"])
    obs, _ = env.reset()  # a gymnasium-robotics env of the policy's task: raw arrays go in
    feed = {k: np.asarray(obs[k], np.float32)[None] for k in ("observation", "desired_goal")}
    action = sess.run(["action"], feed)[0][0]  # the normalizer and max_u are inside the graph

The graph (written by ``erher_common::onnx``, into every ``policy/`` export and by
``erher-learner export --format onnx``) takes ``observation`` [N, obs_dim] and ``desired_goal``
[N, goal_dim] float32 and returns ``action`` [N, act_dim] float32.

This script loads the model with onnxruntime (which refuses a truncated or malformed file), checks
the CRC-32 the model carries in its last metadata entry (``erher.crc32``: a flipped bit in a weight
is still a valid protobuf, so only the checksum catches it), checks the inputs' widths, runs the
model and writes the actions::

    .deps/onnx-venv/bin/python deploy/check_onnx.py MODEL.onnx                 # summary only
    .deps/onnx-venv/bin/python deploy/check_onnx.py MODEL.onnx --inputs IN --out OUT

``IN`` is an ``.npz`` with arrays ``observation`` and ``desired_goal``, or a raw file of
little-endian float32 rows of ``obs_dim + goal_dim`` values each (observation, then goal).
``OUT`` ends in ``.npy`` (numpy array) or is written as raw little-endian float32 rows of
``act_dim`` values; without ``--out`` the actions are printed as JSON. ``--no-crc`` skips the
checksum (a model not written by erher). Any problem: one ``check_onnx: error:`` line naming the
file, exit 2. ``deploy/setup-onnx.sh`` makes the venv.
"""

import json
import sys
import zlib

import numpy as np

CRC_KEY = "erher.crc32"


class CheckError(Exception):
    """A problem with a named file; printed as one line."""


def _varint(n):
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def crc_trailer(value):
    """The protobuf encoding of ModelProto.metadata_props (field 14) = {key: CRC_KEY, value}."""
    k, v = CRC_KEY.encode(), value.encode()
    inner = b"\x0a" + _varint(len(k)) + k + b"\x12" + _varint(len(v)) + v
    return b"\x72" + _varint(len(inner)) + inner


def check_crc(path, data, meta):
    """The file's bytes before the trailing CRC entry must have that CRC-32."""
    value = meta.get(CRC_KEY)
    if value is None:
        raise CheckError(f"{path}: no `{CRC_KEY}` metadata entry (not written by erher? --no-crc skips the check)")
    trailer = crc_trailer(value)
    if not data.endswith(trailer):
        raise CheckError(f"{path}: `{CRC_KEY}` is not the last field of the file (truncated or changed)")
    actual = "%08x" % (zlib.crc32(data[: len(data) - len(trailer)]) & 0xFFFFFFFF)
    if actual != value:
        raise CheckError(f"{path}: CRC-32 {actual} does not match its `{CRC_KEY}` {value} (corrupted)")


def width(arg):
    """The fixed last dimension of an input or output, or None."""
    shape = arg.shape
    return shape[-1] if len(shape) == 2 and isinstance(shape[-1], int) else None


def load(path, check_crc_entry=True):
    """(session, metadata dict, {name: width}) of the model at ``path``."""
    import onnxruntime as ort

    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise CheckError(f"{path}: cannot read: {e.strerror or e}") from None
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    try:
        sess = ort.InferenceSession(path, sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own exception types
        msg = " ".join(str(e).split())
        raise CheckError(f"{path}: onnxruntime refuses the model: {msg}") from None
    meta = sess.get_modelmeta().custom_metadata_map
    if check_crc_entry:
        check_crc(path, data, meta)
    names = [i.name for i in sess.get_inputs()]
    if names != ["observation", "desired_goal"] or [o.name for o in sess.get_outputs()] != ["action"]:
        raise CheckError(f"{path}: inputs {names} / outputs {[o.name for o in sess.get_outputs()]} are not "
                         "['observation', 'desired_goal'] / ['action']")
    widths = {a.name: width(a) for a in [*sess.get_inputs(), *sess.get_outputs()]}
    if None in widths.values():
        raise CheckError(f"{path}: inputs and outputs must be [N, width] with a fixed width, got {widths}")
    return sess, meta, widths


def read_inputs(path, widths):
    od, gd = widths["observation"], widths["desired_goal"]
    try:
        if path.endswith(".npz"):
            with np.load(path) as z:
                o, g = z["observation"], z["desired_goal"]
        else:
            raw = np.fromfile(path, dtype="<f4")
            if raw.size % (od + gd):
                raise CheckError(f"{path}: {raw.size} float32 values are not rows of {od} + {gd}")
            rows = raw.reshape(-1, od + gd)
            o, g = rows[:, :od], rows[:, od:]
    except (OSError, KeyError, ValueError) as e:
        raise CheckError(f"{path}: cannot read inputs: {e}") from None
    o, g = np.ascontiguousarray(o, dtype=np.float32), np.ascontiguousarray(g, dtype=np.float32)
    for name, a, d in [("observation", o, od), ("desired_goal", g, gd)]:
        if a.ndim != 2 or a.shape[1] != d:
            raise CheckError(f"{path}: {name} has shape {a.shape}, the model takes [N, {d}]")
    if o.shape[0] != g.shape[0]:
        raise CheckError(f"{path}: {o.shape[0]} observations but {g.shape[0]} goals")
    return o, g


def main(argv):
    args = argv[1:]
    if not args or args[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if args else 2
    model, inputs, out, crc = args[0], None, None, True
    rest = args[1:]
    while rest:
        flag = rest.pop(0)
        if flag == "--no-crc":
            crc = False
        elif flag in ("--inputs", "--out") and rest:
            if flag == "--inputs":
                inputs = rest.pop(0)
            else:
                out = rest.pop(0)
        else:
            raise CheckError(f"{flag}: unknown flag or missing value (see --help)")
    sess, meta, widths = load(model, crc)
    if inputs is None:
        print(f"{model}: {meta.get('erher.gym_id', '?')} policy version {meta.get('erher.policy_version', '?')}: "
              f"observation {widths['observation']} + desired_goal {widths['desired_goal']} -> action {widths['action']}")
        return 0
    o, g = read_inputs(inputs, widths)
    try:
        (u,) = sess.run(["action"], {"observation": o, "desired_goal": g})
    except Exception as e:
        raise CheckError(f"{model}: onnxruntime cannot run the model on {inputs}: {' '.join(str(e).split())}") from None
    u = np.asarray(u, dtype=np.float32)
    if out is None:
        json.dump({"actions": u.astype(np.float64).tolist()}, sys.stdout)
        print()
    else:
        try:
            if out.endswith(".npy"):
                np.save(out, u)
            else:
                u.astype("<f4").tofile(out)
        except OSError as e:
            raise CheckError(f"{out}: cannot write: {e.strerror or e}") from None
        print(f"{model}: {u.shape[0]} actions of {u.shape[1]} written to {out}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv))
    except CheckError as e:
        print(f"check_onnx: error: {e}", file=sys.stderr)
        sys.exit(2)
