"""Temporal semantic buffer, class density and semantic entropy (thesis §3.3.4, §3.5.3).

The buffer holds the detector's labels of the last N = 10 decisions. From it: the rationalized
class density e, the mean over the N decisions of the number of distinct classes detected (the
thesis text's definition; decisions before the first count as nothing detected, so e ramps up);
the lingering penalty strength ``S_LIN = 1 / (1 + e^2)`` (thesis eq. 3.8); and the Shannon entropy
of the buffer's labels (thesis eq. 3.1), a metric. ``class_density_change`` is thesis eq. 3.9 read
literally; docs/semantics.md says why the defaults follow the text instead.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct

from octovox_jax.scenes.bank import VOC_CLASSES
from octovox_jax.semantics.detector import Detections


@dataclasses.dataclass(frozen=True)
class EntropyConfig:
    """Temporal buffer settings.

    Attributes:
        buffer_len: N, decisions held in the buffer (10).
        num_classes: C, label classes (the 20 VOC classes).
        log_base: base of the Shannon entropy's logarithm (e: nats).
    """

    buffer_len: int = 10
    num_classes: int = len(VOC_CLASSES)
    log_base: float = math.e

    def __post_init__(self):
        if self.buffer_len < 1 or self.num_classes < 1 or not self.log_base > 1.0:
            raise ValueError(f"invalid entropy config {self}")


@struct.dataclass
class SemanticBuffer:
    """The last N decisions' detections; row 0 is the newest."""

    presence: jax.Array  # bool[N, C] class c was reported at least once at that decision
    counts: jax.Array  # int32[N, C] detections reported as class c at that decision
    dropped: jax.Array  # int32[] distinct classes of the decision pushed out by the last push


def buffer_init(cfg: EntropyConfig) -> SemanticBuffer:
    """An empty buffer (N decisions with nothing detected)."""
    n, c = cfg.buffer_len, cfg.num_classes
    return SemanticBuffer(
        presence=jnp.zeros((n, c), bool),
        counts=jnp.zeros((n, c), jnp.int32),
        dropped=jnp.zeros((), jnp.int32),
    )


def label_histogram(label: jax.Array, detected: jax.Array, cfg: EntropyConfig) -> jax.Array:
    """i32[C] number of detections reported as each class this decision.

    Args:
        label: i32[K] reported class per object slot (-1 where none).
        detected: bool[K] the slot is detected.
        cfg: buffer config.
    """
    onehot = (label[:, None] == jnp.arange(cfg.num_classes)) & detected[:, None]
    return jnp.sum(onehot, axis=0, dtype=jnp.int32)


def buffer_update(
    buf: SemanticBuffer, label: jax.Array, detected: jax.Array, cfg: EntropyConfig
) -> SemanticBuffer:
    """Shift the buffer by one decision and store this decision's labels in row 0.

    Args:
        buf: the buffer of the previous decision.
        label: i32[K] reported class per object slot (-1 where none).
        detected: bool[K] the slot is detected.
        cfg: buffer config.
    """
    hist = label_histogram(label, detected, cfg)
    dropped = jnp.sum(buf.presence[-1], dtype=jnp.int32)
    counts = jnp.concatenate([hist[None], buf.counts[:-1]], axis=0)
    return SemanticBuffer(presence=counts > 0, counts=counts, dropped=dropped)


def buffer_push(buf: SemanticBuffer, det: Detections, cfg: EntropyConfig) -> SemanticBuffer:
    """``buffer_update`` with a detector's ``Detections``."""
    return buffer_update(buf, det.label, det.detected, cfg)


def classes_per_decision(buf: SemanticBuffer) -> jax.Array:
    """i32[N] distinct classes detected at each buffered decision (newest first)."""
    return jnp.sum(buf.presence, axis=1, dtype=jnp.int32)


def class_density(buf: SemanticBuffer) -> jax.Array:
    """f32[] e: mean over the N buffered decisions of the distinct classes detected."""
    return jnp.mean(classes_per_decision(buf).astype(jnp.float32))


def class_density_change(buf: SemanticBuffer) -> jax.Array:
    """f32[] thesis eq. 3.9 read literally: sum_i (M_t[i] - M_{t-1}[i]) = n_newest - n_dropped."""
    return (classes_per_decision(buf)[0] - buf.dropped).astype(jnp.float32)


def linger_strength(e: jax.Array) -> jax.Array:
    """f32[] S_LIN(e) = 1 / (1 + e^2), thesis eq. 3.8 (semantic-entropy agents)."""
    e = jnp.asarray(e, jnp.float32)
    return 1.0 / (1.0 + e * e)


s_lin = linger_strength  # the thesis' name, S^LIN


def shannon_entropy(buf: SemanticBuffer, cfg: EntropyConfig | None = None) -> jax.Array:
    """f32[] Shannon entropy of the buffered labels, in units of ``cfg.log_base`` (default
    ``EntropyConfig()``: nats); 0 when the buffer holds no detection."""
    cfg = EntropyConfig() if cfg is None else cfg
    hist = jnp.sum(buf.counts, axis=0).astype(jnp.float32)
    total = jnp.sum(hist)
    p = hist / jnp.maximum(total, 1.0)
    plogp = jnp.where(p > 0, p * jnp.log(jnp.where(p > 0, p, 1.0)), 0.0)
    return (-jnp.sum(plogp) / math.log(cfg.log_base)).astype(jnp.float32)
