"""Export a trained policy (PPO or SAC) to ONNX: ``python -m octovox_jax.export RUN_DIR``.

The graph is built node by node with ``onnx.helper`` from the checkpoint's actor parameters and
mirrors ``octovox_jax.rl.networks`` (and ``rl.sac.SACActor``) exactly: one input per observation
key (``state`` f32[N, D], ``grid`` f32[N, H, W, C] channels last, transposed to NCHW inside), the
grid zero-padded to the encoder's minimum side, ``SAME`` convolutions padded as XLA pads them, the
encodings concatenated in sorted key order. Outputs ``mean``, ``action`` (PPO
``clip(mean, -c, c) / c``, SAC ``tanh(mean)``) and ``log_std``, each f32[N, 4]. The graph reads
the observation as ``eval.py``'s policies do (without the training rollout's uint8 rounding of the
grid). ``metadata_props`` record the observation layout (``observation_layout``, JSON) and the run.
Needs the ``onnx`` extra; the README's "ONNX export" section shows its use.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

OPSET = 17
IR_VERSION = 8  # the oldest IR that carries opset 17, so older runtimes load the file too
LEAKY_SLOPE = 0.01  # flax.linen.leaky_relu's default negative slope
OUTPUTS = ("mean", "action", "log_std")


class ExportError(RuntimeError):
    """A run cannot be exported (no checkpoint, unknown layout, missing dependency)."""


# ----------------------------------------------------------------------------------------------
# The run
# ----------------------------------------------------------------------------------------------


def _run_config(run) -> dict:
    """The run's ``config.json`` ({} without one; ``load_run`` has checked that it parses)."""
    path = Path(run.path) / "config.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def _algorithm(run, config: dict) -> str:
    recorded = config.get("algorithm")
    if recorded is None:
        from octovox_jax.rl.checkpoint import read_metadata

        recorded = (read_metadata(run.checkpoint).get("metadata") or {}).get("algorithm")
    # Runs without a record: SAC's actor has a log-sigma head, PPO's a log-std parameter.
    found = "sac" if "log_sigma" in run.actor_params else "ppo"
    if recorded is not None and recorded != found:
        raise ExportError(f"run {run.path}: recorded as {recorded} but holds a {found} actor")
    return found


def _sac_log_std_range(config: dict) -> tuple[float, float]:
    from octovox_jax.rl.sac import SACConfig

    cfg = config.get("config") or {}
    lo = cfg.get("log_std_min", SACConfig.log_std_min)
    hi = cfg.get("log_std_max", SACConfig.log_std_max)
    return float(lo), float(hi)


def _stack(run, config: dict) -> int:
    """Decisions stacked in the vector observation: the run's env config, else the default."""
    from octovox_jax.env.config import EpisodeConfig

    episode = (config.get("env_config") or {}).get("episode") or {}
    return int(episode.get("stack", run.env_overrides.get("stack", EpisodeConfig.stack)))


def observation_layout(run, observation_size: dict, stack: int) -> dict:
    """The inputs' layout as recorded in the ONNX metadata (see the module docstring)."""
    from octovox_jax.env.agents import parse_agent
    from octovox_jax.env.observations import ObsLayout
    from octovox_jax.sensors.grid_sensor import CHANNELS

    try:
        layout = ObsLayout.for_agent(parse_agent(run.agent))
    except ValueError as e:
        raise ExportError(f"run {run.path}: {e}") from e
    inputs: dict[str, Any] = {}
    for key in sorted(observation_size):
        shape = list(observation_size[key])
        if key == "state":
            per = layout.size
            if shape != [stack * per]:
                raise ExportError(
                    f"run {run.path}: state has {shape}, agent {run.agent} gives {stack} x {per}"
                )
            parts = [
                {"name": p, "offset": s.start, "size": s.stop - s.start}
                for p, s in layout.slices().items()
            ]
            inputs[key] = {
                "shape": ["N", *shape],
                "dtype": "float32",
                "stack": stack,
                "per_decision": per,
                "parts": parts,
                "order": "the last `stack` decisions' vectors, oldest first: element s * "
                "per_decision + offset + i is part i of decision s",
            }
        elif len(shape) == 3:
            inputs[key] = {
                "shape": ["N", *shape],
                "dtype": "float32",
                "layout": "NHWC",
                "rows": "latitude, northernmost (up) first",
                "columns": "longitude, leftmost first (straight ahead at the centre)",
                "channels": list(CHANNELS),
                "range": [0.0, 1.0],
                "coding": "boundary, obstacle: distance coded (near 1, far 0); "
                "voxel, object: 1 where the cell sees an unscanned voxel / an object",
            }
        else:
            inputs[key] = {"shape": ["N", *shape], "dtype": "float32"}
    return {
        "inputs": inputs,
        "outputs": {
            "mean": "f32[N, 4] the Gaussian's mean (PPO: before the clip; SAC: before tanh)",
            "action": "f32[N, 4] deterministic env action in [-1, 1]: forward, lateral, "
            "vertical, yaw",
            "log_std": "f32[N, 4] log standard deviation (sample mean + exp(log_std) * noise, "
            "then squash as `action` does)",
        },
        "source": "octovox_jax/env/observations.py (parts), sensors/grid_sensor.py (grid)",
    }


# ----------------------------------------------------------------------------------------------
# Graph building
# ----------------------------------------------------------------------------------------------


class _Graph:
    """Nodes and initializers of one ONNX graph, with fresh tensor names."""

    def __init__(self):
        self.nodes: list = []
        self.initializers: list = []
        self._count = 0

    def name(self, hint: str) -> str:
        self._count += 1
        return f"{hint}_{self._count}"

    def const(self, hint: str, value) -> str:
        from onnx import numpy_helper

        name = self.name(hint)
        arr = np.asarray(value)
        arr = arr.astype(np.int64 if arr.dtype.kind in "iu" else np.float32)
        self.initializers.append(numpy_helper.from_array(arr, name))
        return name

    def op(self, op_type: str, inputs: list[str], hint: str | None = None, **attrs) -> str:
        from onnx import helper

        out = self.name(hint or op_type.lower())
        self.nodes.append(helper.make_node(op_type, inputs, [out], **attrs))
        return out

    # Layers ------------------------------------------------------------------------------------

    def dense(self, x: str, p: dict, hint: str) -> str:
        w = self.const(f"{hint}_kernel", np.asarray(p["kernel"]))
        b = self.const(f"{hint}_bias", np.asarray(p["bias"]))
        return self.op("Gemm", [x, w, b], hint)

    def conv(self, x: str, p: dict, stride: int, same: bool, size: tuple[int, int], hint: str):
        """A ``networks.Conv`` on NCHW ``x`` of spatial ``size``; returns (out, out size)."""
        kernel = np.asarray(p["kernel"])  # HWIO
        k = kernel.shape[0]
        pads = [0, 0, 0, 0]  # top, left, bottom, right
        if same:  # networks._same_pad
            for axis, side in enumerate(size):
                total = max((-(-side // stride) - 1) * stride + k - side, 0)
                pads[axis], pads[axis + 2] = total // 2, total - total // 2
        w = self.const(f"{hint}_kernel", kernel.transpose(3, 2, 0, 1))  # OIHW
        b = self.const(f"{hint}_bias", np.asarray(p["bias"]))
        y = self.op(
            "Conv", [x, w, b], hint, kernel_shape=[k, k], strides=[stride, stride], pads=pads
        )
        out = tuple((s + pads[a] + pads[a + 2] - k) // stride + 1 for a, s in enumerate(size))
        return y, out

    def leaky(self, x: str) -> str:
        return self.op("LeakyRelu", [x], alpha=LEAKY_SLOPE)

    def swish(self, x: str) -> str:
        return self.op("Mul", [x, self.op("Sigmoid", [x])], "swish")

    def flatten_nhwc(self, x: str) -> str:
        """NCHW -> the NHWC flatten of ``x.reshape(N, -1)`` in JAX."""
        return self.op("Flatten", [self.op("Transpose", [x], perm=[0, 2, 3, 1])], axis=1)


def _visual_encoder(g: _Graph, x: str, p: dict, kind: str, size: tuple[int, int]) -> str:
    """``networks.VISUAL_ENCODERS[kind]`` on NCHW ``x`` (already padded to the minimum side)."""
    convs = {"simple": (4, 2), "nature_cnn": (4, 2, 1), "match3": (1, 1)}
    if kind in convs:
        for i, stride in enumerate(convs[kind]):
            x, size = g.conv(x, p[f"Conv_{i}"], stride, False, size, f"enc_conv{i}")
            x = g.leaky(x)
        return g.leaky(g.dense(g.flatten_nhwc(x), p["Dense_0"], "enc_dense"))
    if kind == "fully_connected":
        return g.leaky(g.dense(g.flatten_nhwc(x), p["Dense_0"], "enc_dense"))
    if kind == "resnet":
        stacks = sorted(k for k in p if k.startswith("Conv_"))
        blocks = sorted(
            (k for k in p if k.startswith("_ResNetBlock_")), key=lambda k: int(k.rsplit("_", 1)[1])
        )
        per_stack = len(blocks) // max(len(stacks), 1)
        for i, name in enumerate(sorted(stacks, key=lambda k: int(k.rsplit("_", 1)[1]))):
            x, size = g.conv(x, p[name], 1, True, size, f"enc_stack{i}")
            x = g.op("MaxPool", [x], kernel_shape=[3, 3], strides=[2, 2])
            size = tuple((s - 3) // 2 + 1 for s in size)
            for j in range(per_stack):
                bp = p[blocks[i * per_stack + j]]
                h, _ = g.conv(g.swish(x), bp["Conv_0"], 1, True, size, f"enc_block{i}{j}a")
                h, _ = g.conv(g.swish(h), bp["Conv_1"], 1, True, size, f"enc_block{i}{j}b")
                x = g.op("Add", [x, h], "residual")
        x = g.flatten_nhwc(g.swish(x))
        return g.op("Relu", [g.dense(x, p["Dense_0"], "enc_dense")])
    raise ExportError(f"unknown visual encoder {kind!r}")


def build_model(
    actor_params: dict,
    observation_size: dict,
    network,
    algorithm: str,
    action_clip: float = 3.0,
    log_std_range=(-20.0, 2.0),
    metadata: dict | None = None,
):
    """The actor as an ``onnx.ModelProto`` (see the module docstring).

    Args:
        actor_params: the actor's parameter tree (``networks.Actor`` or ``sac.SACActor``).
        observation_size: the env's ``observation_size`` (key -> shape).
        network: the run's ``networks.NetworkConfig``.
        algorithm: "ppo" or "sac".
        action_clip: PPO's ``c`` of ``clip(a, -c, c) / c``.
        log_std_range: SAC's clamp of its log-sigma head.
        metadata: string key/value pairs for ``metadata_props`` (values JSON-encoded if not str).
    """
    from onnx import TensorProto, checker, helper

    from octovox_jax.rl.networks import MIN_RESOLUTION

    g = _Graph()
    body = actor_params["NetworkBody_0"]
    inputs, parts = [], []
    for key in sorted(observation_size):
        shape = tuple(observation_size[key])
        inputs.append(helper.make_tensor_value_info(key, TensorProto.FLOAT, ["N", *shape]))
        if len(shape) == 1:
            parts.append(key)
            continue
        if len(shape) != 3:
            raise ExportError(f"observation {key!r} has shape {shape}: expected [D] or [H, W, C]")
        x = g.op("Transpose", [key], f"{key}_nchw", perm=[0, 3, 1, 2])
        side = MIN_RESOLUTION[network.vis_encode_type]
        size = (max(shape[0], side), max(shape[1], side))
        if size != shape[:2]:  # networks._pad_to: zeros at the bottom and right
            pads = g.const("pads", [0, 0, 0, 0, 0, 0, size[0] - shape[0], size[1] - shape[1]])
            x = g.op("Pad", [x, pads], f"{key}_padded")
        parts.append(_visual_encoder(g, x, body[f"encoder_{key}"], network.vis_encode_type, size))
    h = g.op("Concat", parts, "encoded", axis=1) if len(parts) > 1 else parts[0]
    dense = body["LinearEncoder_0"]
    for i in range(len(dense)):
        h = g.swish(g.dense(h, dense[f"Dense_{i}"], f"hidden{i}"))
    mean = g.dense(h, actor_params["mu"], "mu")
    if algorithm == "ppo":
        c = float(action_clip)
        clipped = g.op("Clip", [mean, g.const("lo", np.float32(-c)), g.const("hi", np.float32(c))])
        action = g.op("Div", [clipped, g.const("clip", np.float32(c))])
        log_std = g.const("log_std", np.asarray(actor_params["log_std"]))
        log_std = g.op("Expand", [log_std, g.op("Shape", [mean])])  # state-independent
    elif algorithm == "sac":
        action = g.op("Tanh", [mean])
        lo, hi = log_std_range
        raw = g.dense(h, actor_params["log_sigma"], "log_sigma")
        log_std = g.op("Clip", [raw, g.const("lo", np.float32(lo)), g.const("hi", np.float32(hi))])
    else:
        raise ExportError(f"unknown algorithm {algorithm!r}: expected ppo or sac")
    for name, src in zip(OUTPUTS, (mean, action, log_std), strict=True):
        g.nodes.append(helper.make_node("Identity", [src], [name]))
    a = int(np.shape(actor_params["mu"]["bias"])[0])
    outputs = [helper.make_tensor_value_info(n, TensorProto.FLOAT, ["N", a]) for n in OUTPUTS]
    graph = helper.make_graph(
        g.nodes, f"octovox_{algorithm}_actor", inputs, outputs, initializer=g.initializers
    )
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET)],
        ir_version=IR_VERSION,
        producer_name="octovox_jax",
        doc_string=f"octovox_jax {algorithm.upper()} policy: see metadata_props "
        f"observation_layout for the inputs",
    )
    for k, v in (metadata or {}).items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v if isinstance(v, str) else json.dumps(v)
    checker.check_model(model)
    return model


# ----------------------------------------------------------------------------------------------
# Entry points
# ----------------------------------------------------------------------------------------------


def _import_onnx() -> None:
    try:
        import onnx  # noqa: F401
    except ImportError as e:
        raise ExportError(
            'ONNX export needs the onnx package: pip install -e ".[onnx]" (or pip install onnx)'
        ) from e


def export_run(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """Write the latest checkpoint's policy of ``run_dir`` as ONNX; returns the file written.

    Args:
        run_dir: a training run directory (``train.py``'s ``--out``).
        out: the ONNX file (default ``RUN_DIR/policy.onnx``).

    Raises:
        ExportError: no run or checkpoint there, a corrupt one, or onnx is not installed.
    """
    from octovox_jax.eval.policy import RunError, load_run
    from octovox_jax.rl.checkpoint import CheckpointError

    _import_onnx()
    seeds = sorted(Path(run_dir).glob("seed-*/checkpoints"))
    if seeds and not (Path(run_dir) / "checkpoints").is_dir():
        raise ExportError(
            f"{run_dir} holds a --num-seeds run: export one seed, e.g. {seeds[0].parent}"
        )
    try:
        run = load_run(run_dir)
    except (RunError, CheckpointError) as e:
        raise ExportError(str(e)) from e
    config = _run_config(run)
    algorithm = _algorithm(run, config)
    obs_size = run.observation_size
    if obs_size is None:
        from octovox_jax.env.env import make_env

        overrides = {k: v for k, v in run.env_overrides.items() if k != "scene"}
        try:
            obs_size = make_env(run.agent, run.scene, **overrides).observation_size
        except ValueError as e:
            raise ExportError(f"run {run.path}: no observation sizes recorded ({e})") from e
    obs_size = {k: [v] if isinstance(v, int) else list(v) for k, v in obs_size.items()}
    layout = observation_layout(run, obs_size, _stack(run, config))
    log_range = _sac_log_std_range(config) if algorithm == "sac" else (-20.0, 2.0)
    meta = {
        "observation_layout": layout,
        "algorithm": algorithm,
        "agent": run.agent,
        "scene": run.scene,
        "env_overrides": run.env_overrides,
        "network": asdict(run.network),
        "step": run.step,
        "checkpoint": run.checkpoint.name,
        "opset": OPSET,
    }
    if algorithm == "ppo":
        meta["action_clip"] = run.action_clip
    model = build_model(
        run.actor_params, obs_size, run.network, algorithm, run.action_clip, log_range, meta
    )
    path = Path(out) if out is not None else Path(run_dir) / "policy.onnx"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(model.SerializeToString())
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m octovox_jax.export",
        description="Write a trained run's policy (PPO or SAC) as an ONNX file.",
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="training run directory (train.py --out)")
    p.add_argument("--out", default=None, help="the ONNX file (default: RUN_DIR/policy.onnx)")
    args = p.parse_args(argv)
    try:
        path = export_run(args.run_dir, args.out)
    except ExportError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
