"""The patient's pipeline, one tick at a time: receive checks, estimate, bound, governor; watchdog, rejoin.

``LivePipeline`` wraps a ``tipcast.Pipeline`` (the object the demo and ``bench-latency`` run: the
receive checks, the gated estimator, the bound, the governor), so every datagram gets the same checks
(HMAC, replay window, too early, plausibility) and every frame tick the same estimate, radius and command;
``Pipeline.save`` / ``load`` is how a restart gets it back without refitting. Two additions for a
program that runs unattended in front of a robot:

- **watchdog** (``hold``): while set, every frame tick's governor sees an infinite radius, so a lost tick
  brakes to rest and holds instead of following the estimator's prediction (the patient sets it when no
  valid packet came for ``--watchdog-s``; the first valid packet clears it);
- **rejoin** (``start(first_seq, command)``): a pipeline that starts mid-stream (after a restart, or after
  the surgeon came back far ahead) starts its estimator and bound afresh at ``first_seq`` — online state
  is *reset*, not restored — while the governor starts *at rest at the last command sent* (from the
  ``CommandSnapshot``), so the first commands are a governed rejoin: they converge on the received
  position within the step, speed, acceleration and box limits instead of jumping there.

Frames and ticks. Packets are frames of the recording at its rate (30 Hz for JIGSAWS; the v1 wire format's
rate). The patient may tick faster (``--rate``): a tick that reaches a frame's due time runs the
pipeline for it (``frame_tick``); a tick between frames extrapolates that frame's command along its last
governed step, ``c_k + f·(c_k − c_{k−1})`` for the fraction f ∈ [0, 1] of the frame elapsed, clipped to
the box. Sampled at the frame ticks, the command stream is exactly the governor's (the limits are checked
there); between them it moves on a straight line at the governor's last speed.
"""

from __future__ import annotations

import math
import mmap
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tipcast.kinematics.schema import field
from tipcast.kinematics.trial import Trial
from tipcast.runtime.packet import PacketError, decode
from tipcast.runtime.pipeline import Pipeline
from tipcast.runtime.streaming import LiveSafety, SafeTick
from tipcast.safety import Limits
from tipcast.safety.governor import WAITING

_INF2 = np.full(2, np.inf)
#: the two PSM rotation matrices of a frame, [left, right] (the quaternions of the ROS poses)
ROTATIONS = (field("psm_left", "rotation"), field("psm_right", "rotation"))


def quaternion(m: list[float]) -> list[float] | None:
    """The unit quaternion (x, y, z, w: ROS's order) of a row-major 3x3 rotation matrix, by Shepperd's
    method (the largest of the four diagonal combinations, so no division by a small number), normalised;
    None if the matrix is not close to a rotation (|det − 1| ≥ 0.1) or not finite. By hand: scipy's
    ``Rotation.from_matrix`` takes ~0.8 ms (it orthonormalises by SVD), this ~5 µs, once per frame."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    det = m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20) + m02 * (m10 * m21 - m11 * m20)
    if not abs(det - 1.0) < 0.1:  # not (close to) a rotation: zero, a reflection, NaN
        return None
    tr = m00 + m11 + m22
    if tr >= max(m00, m11, m22):
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        q = [(m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s] if s > 0 else None
    elif m00 >= m11 and m00 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 0.0))
        q = [0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s] if s > 0 else None
    elif m11 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m11 - m00 - m22, 0.0))
        q = [(m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s] if s > 0 else None
    else:
        s = 2.0 * math.sqrt(max(1.0 + m22 - m00 - m11, 0.0))
        q = [(m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s] if s > 0 else None
    if q is None:
        return None
    n = math.sqrt(sum(x * x for x in q))
    if not (math.isfinite(n) and n > 0):
        return None
    return [x / n for x in q]


class Watchdog:
    """The pipeline's ``LiveSafety`` with a hold switch: while ``hold`` is set, a tick without a packet
    gives the governor an infinite radius (it brakes to rest and holds); the bound runs as always. Wraps
    the instance a ``Pipeline`` built (everything else is delegated to it)."""

    def __init__(self, inner: LiveSafety) -> None:
        self.inner = inner
        self.hold = False
        self.away = False  # the operator is away (console/operator_present false): hold, packets or not

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def step(self, frame: np.ndarray | None, estimate: np.ndarray) -> SafeTick:
        if not self.away and (not self.hold or frame is not None):
            return self.inner.step(frame, estimate)
        radius = self.inner.bound.step(frame, estimate)
        command, state = self.inner.governor.step(estimate, _INF2, False)
        return SafeTick(estimate, radius, command, state, False)

    def start_at(self, command: np.ndarray) -> None:
        """Start the (freshly reset) governor at rest at ``command`` instead of at the first packet."""
        self.inner.governor.start_at(command)


def build_pipeline(trials: Sequence[Trial], estimator: str | None = None, checkpoint: str | None = None,
                   backend: str = "eager") -> Pipeline:
    """``tipcast.Pipeline`` fitted on ``trials``: a classical estimator by name (default damped velocity)
    or a checkpoint's network inside ``combined``; the bound calibrated on the validation user only."""
    if checkpoint is not None:
        return Pipeline.from_checkpoint(checkpoint, trials, backend=backend)
    return Pipeline.for_estimator(estimator or "damped-velocity", trials)


class CommandSnapshot:
    """The last command sent, in a memory-mapped file: written every tick (a 64-byte store, no system call)
    and kept by the kernel's page cache when the process is killed (-9 included), so a restarted patient
    resumes from where the robot was last told to be. Layout: float64 [valid flag, seq, command (6)]."""

    SIZE = 8 * 8

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            if os.fstat(fd).st_size != self.SIZE:
                os.ftruncate(fd, self.SIZE)
            self._mm = mmap.mmap(fd, self.SIZE)
        finally:
            os.close(fd)
        self._a = np.frombuffer(self._mm, dtype=np.float64)

    def read(self, limits: Limits | None = None) -> tuple[int, np.ndarray] | None:
        """(seq, command) of the last tick written, or None (never written, corrupt, outside the box)."""
        a = self._a.copy()
        if a[0] != 1.0 or not np.isfinite(a).all():
            return None
        cmd = a[2:]
        if limits is not None and (np.any(cmd < limits.lo) or np.any(cmd > limits.hi)):
            return None
        return int(a[1]), cmd

    def write(self, seq: int, command: np.ndarray) -> None:
        self._a[2:] = command
        self._a[1] = seq
        self._a[0] = 1.0

    def close(self) -> None:
        self._a = None  # type: ignore[assignment]
        self._mm.close()


class LivePipeline:
    """Datagrams in, one ``SafeTick`` per frame out (see the module docstring); ``start`` before the first
    frame tick."""

    def __init__(self, pipeline: Pipeline, key: bytes | None, *, insecure: bool = False) -> None:
        pipeline.use_key(key, insecure=insecure)
        self.pipeline = pipeline
        self.limits = pipeline.limits
        self.streaming = pipeline.streaming
        self.receiver = pipeline.receiver
        self.safety = Watchdog(pipeline.safety)
        self.streaming.safety = self.safety  # type: ignore[assignment]  (a LiveSafety with a hold switch)
        self.key = key
        self.rotation: np.ndarray | None = None  # (2, 4) quaternions of the last received frame
        self.last: SafeTick | None = None
        self.last_seq = -1  # the frame of ``last``
        self.prev_command: np.ndarray | None = None
        # command_at's per-frame cache: the frame tick it was made for, (command, step) as plain floats
        self._step_of: SafeTick | None = None
        self._step: tuple[list[float], list[float]] | None = None
        lo, hi = np.broadcast_to(self.limits.lo, (6,)), np.broadcast_to(self.limits.hi, (6,))
        self._lo, self._hi = lo.tolist(), hi.tolist()
        self.started = False
        self.rejoined_from: np.ndarray | None = None

    @property
    def hold(self) -> bool:
        return self.safety.hold

    @hold.setter
    def hold(self, value: bool) -> None:
        self.safety.hold = value

    def peek_seq(self, data: bytes) -> int | None:
        """The sequence number of an authentic datagram (None if it is not one); changes nothing."""
        try:
            return decode(data, self.key).seq
        except PacketError:
            return None

    def start(self, first_seq: int, command: np.ndarray | None = None) -> None:
        """Start (or restart) the stream at frame ``first_seq``: estimator and bound afresh; the governor at
        rest at ``command`` (the last command sent) if given, else at the first packet. The receiver's
        replay window and counters carry on (a restart must never re-accept an old packet)."""
        self.streaming.first_tick = first_seq
        self.streaming.reset()
        self.receiver.features.reset()
        if command is not None:
            self.safety.start_at(command)
        self.rejoined_from = None if command is None else np.array(command, float)
        self.last, self.prev_command, self.started = None, None, True
        self._step_of = None

    def handle_datagram(self, data: bytes, arrival_ns: int) -> str:
        """One datagram through the receiver's checks: "on_time", "late" or the rejection reason."""
        return self.receiver.handle_datagram(data, arrival_ns)

    @property
    def next_frame(self) -> int:
        return self.streaming.tick_index

    def frame_tick(self) -> SafeTick:
        """Run the pipeline for frame ``next_frame`` (the critical path: estimate, radius, command)."""
        self.receiver.tick()
        self.prev_command = None if self.last is None else self.last.command
        self._step_of = None
        assert self.streaming.last is not None
        self.last = self.streaming.last
        return self.last

    def command_at(self, fraction: float) -> np.ndarray:
        """The command ``fraction`` of a frame after the last frame tick (see the module docstring)."""
        last = self.last
        assert last is not None, "no frame tick yet"
        if self._step_of is not last:  # once per frame: the step as plain floats (every tick reads it)
            self._step_of = last
            moving = self.prev_command is not None and not np.any(last.state == WAITING)
            self._step = None if not moving else (last.command.tolist(),
                                                  (last.command - self.prev_command).tolist())
        if self._step is None or fraction <= 0.0:
            return last.command
        # plain floats, not numpy: ~2 µs instead of ~15 µs for six values, on every tick between frames
        f = min(fraction, 1.0)
        c, d = self._step
        return np.array([min(max(ci + f * di, lo), hi)
                         for ci, di, lo, hi in zip(c, d, self._lo, self._hi, strict=True)])

    def prepare(self, frame_seq: int | None = None) -> None:
        """Between ticks, after a frame tick: the estimator's and the bound's deferred work, and the
        orientation of frame ``frame_seq`` if it was received."""
        self.receiver.prepare()
        if frame_seq is not None and self.last is not None and self.last.received:
            # the frame is still in its ring slot (reused only ``capacity`` frames later)
            frame = self.streaming._frames[frame_seq % self.streaming.capacity]
            q = [quaternion(frame[s].tolist()) for s in ROTATIONS]
            if all(x is not None for x in q):  # a degenerate recorded matrix: keep the last orientation
                self.rotation = np.array(q)


__all__ = ["ROTATIONS", "CommandSnapshot", "LivePipeline", "Watchdog", "build_pipeline", "quaternion"]
