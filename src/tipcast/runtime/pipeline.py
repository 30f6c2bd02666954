"""``tipcast.Pipeline``: the patient side as one object — packets in, one safe tick out.

    pipe = Pipeline.for_estimator("damped-velocity", trials)       # fit, calibrate on user C, limits
    pipe = Pipeline.from_checkpoint("runs/informer")               # a `tipcast train` run directory
    pipe.offer(packet)                                             # whenever a packet arrives
    tick = pipe.tick()                                             # once per tick of the robot's clock
    tick.estimate, tick.radius, tick.command, tick.state           # metres, metres per arm, metres, names

What it holds, in the order a tick runs them (the order ``tipcast evaluate`` scores offline, so a
pipeline's numbers are the benchmark's numbers on the same received pattern; tested):

1. the receive checks (``runtime.receiver.Receiver``: too early, implausible, replayed, late), which
   count every refused packet by reason;
2. the estimator, behind its plausibility gate (every constructor installs one: an absurd packet is
   dropped and counted, never estimated from);
3. the error bound (``safety.ConformalBound``): a radius per arm, calibrated on the validation user and
   updated online from the receiver's own shadow errors;
4. the governor (``safety.Governor``): the command the robot gets, never faster than the surgeon's own
   hand (the training users' limits), holding when the radius is too wide.

The demo, ``bench-latency`` and the robot bridge all run this object, so what they measure is what a user
holds. A tick is causal by construction: tick t reads only packet t's slot (a packet for a past tick is
refused as late).

``save(dir)`` writes ``pipeline.json`` (and the network's checkpoint, if any, beside it): the fitted
estimator with its gate, the calibration with its online state θ, the governor's limits. ``load(dir)``
gives a pipeline that estimates the same numbers. What one stream's ticks left behind (the buffered
packets, the estimator's and the governor's state) is not saved: a loaded pipeline starts a new stream, and
its first commands are a governed rejoin.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tipcast.estimators.base import Estimator
from tipcast.estimators.gate import PlausibilityGate
from tipcast.estimators.registry import make_estimator
from tipcast.io import write_json
from tipcast.kinematics import load_or_synthesize, split_by_user
from tipcast.kinematics.schema import FRAME_RATE_HZ
from tipcast.kinematics.splits import PROTOCOL_SPLIT, Split, UserSplit
from tipcast.kinematics.trial import Trial
from tipcast.protocol.streams import fit_streams
from tipcast.runtime.packet import Packet
from tipcast.runtime.persist import Decoder, Encoder, PersistError, decode_estimator, encode_estimator
from tipcast.runtime.receiver import Receiver
from tipcast.runtime.streaming import LiveSafety, StreamingEstimator
from tipcast.safety import STATES, ConformalBound, Limits
from tipcast.safety.calibration import (
    bound_from_dict,
    calibrate_bound,
    calibration_limits,
    calibration_path,
    limits_from_dict,
    load_calibration,
)

PIPELINE_FORMAT = "tipcast-pipeline-v1"
PIPELINE_FILE = "pipeline.json"
MODEL_FILE = "model.pt"


@dataclass(frozen=True)
class Tick:
    """One tick's output. Positions in metres, ``radius`` per arm (left, right; ∞ before the first packet),
    ``state`` per arm: waiting / tracking / predicting / holding / rejoining. ``received``: the tick had its
    packet and the gate let it through; ``rejected``: why the gate refused the tick's packet (or None)."""

    index: int
    t: float
    estimate: np.ndarray
    radius: np.ndarray
    command: np.ndarray
    state: tuple[str, str]
    received: bool
    rejected: str | None = None


class Pipeline:
    """Receive checks → gated estimator → error bound → governor, one tick at a time (see the module).

    ``estimator`` must be fitted; ``gate`` replaces its plausibility gate (an estimator fitted on trials
    already has one; one without a gate is refused: this object commands a robot). ``bound``: a calibrated
    ``ConformalBound``; ``limits``: the governor's ``Limits``. ``adaptive``: the bound's online update;
    ``r_max`` (m): the radius beyond which the governor holds (None: its default). ``key``: the HMAC key of
    raw datagrams given to ``receive`` (None: unauthenticated datagrams are accepted; ``offer`` takes
    packets a transport has already checked). ``rate_hz``: the tick rate the estimator and limits were
    fitted at.
    """

    def __init__(self, estimator: Estimator, bound: ConformalBound, limits: Limits, *,
                 gate: PlausibilityGate | None = None, adaptive: bool = True, r_max: float | None = None,
                 key: bytes | None = None, rate_hz: float = FRAME_RATE_HZ, capacity: int = 256) -> None:
        if "mean_position_" not in vars(estimator):
            raise ValueError(f"Pipeline: the estimator {estimator.name!r} is not fitted (fit it on training "
                             "streams, or use Pipeline.for_estimator)")
        if gate is not None:
            estimator.set_gate(gate)
        if "gate_" not in vars(estimator):
            raise ValueError(f"Pipeline: the estimator {estimator.name!r} has no plausibility gate; a "
                             "pipeline commands a robot: give gate=PlausibilityGate.learn(training_trials)")
        if not rate_hz > 0:
            raise ValueError(f"Pipeline: rate_hz must be > 0, got {rate_hz}")
        self.estimator, self.limits, self.rate_hz = estimator, limits, float(rate_hz)
        self.adaptive, self.r_max, self.capacity = adaptive, r_max, capacity
        self.safety = LiveSafety(bound, limits, adaptive, r_max)
        self.safety.bound.theta = bound.theta  # LiveSafety copies the calibration; its online state θ too
        self.streaming = StreamingEstimator(estimator, capacity, safety=self.safety, rate_hz=self.rate_hz)
        self.receiver = Receiver(self.streaming, key=key, insecure=key is None)
        self.checkpoint: Path | None = None  # the network's checkpoint file, for ``save``
        self.backend = "eager"

    # -- constructors -------------------------------------------------------------------------------------
    @classmethod
    def for_estimator(cls, estimator: str | Estimator = "damped-velocity",
                      trials: Sequence[Trial] | None = None, *, data: str | Path | None = None,
                      task: str = "Knot_Tying",
                      users: UserSplit = PROTOCOL_SPLIT, alpha: float = 0.05, **kw: Any) -> Pipeline:
        """A pipeline around ``estimator`` (a registry name or an estimator; fitted here on the training
        users' streams unless already fitted), its bound calibrated on the validation users (never the test
        users), the governor's limits from the training users' motion. ``trials``: the recording (default:
        ``load_or_synthesize(data, task)``, the built-in synthetic set without ``data``)."""
        split = _split(trials, data, task, users)
        est = make_estimator(estimator) if isinstance(estimator, str) else estimator
        if "mean_position_" not in vars(est):
            streams = fit_streams(split.train)
            if est.name == "combined":  # its weights' settings are fitted on the validation user
                est.fit(streams, weight_streams=fit_streams(split.val))  # type: ignore[call-arg]
            else:
                est.fit(streams)
        bound = calibrate_bound(est, split, alpha)
        return cls(est, bound, Limits.from_trials(split.train), rate_hz=split.train[0].rate_hz, **kw)

    @classmethod
    def from_checkpoint(cls, path: str | Path, trials: Sequence[Trial] | None = None, *,
                        data: str | Path | None = None, task: str = "Knot_Tying", backend: str = "eager",
                        combined: bool | None = None, alpha: float = 0.05, **kw: Any) -> Pipeline:
        """The pipeline of a ``tipcast train`` run directory (or a ``.pt`` file).

        With a ``pipeline.json`` there (``tipcast train`` writes one), everything comes from it: the gate,
        the calibration, the limits (``load``). Otherwise the gate and the limits are learnt from the
        training users of ``trials`` (or ``data``/``task``; the built-in synthetic set without either) and
        the bound is the checkpoint's ``calibration.json`` (bare network) or calibrated here. ``combined``:
        the network inside the online combination with damped velocity, as the demo runs it (True), or the
        network alone (False); None (default): what the saved ``pipeline.json`` holds, else combined.
        ``backend``: "eager", "torchscript" or "onnx" (exported on the fly)."""
        path = Path(path)
        run_dir = path if path.is_dir() else path.parent
        saved = run_dir / PIPELINE_FILE
        if saved.is_file() and trials is None and data is None and combined in (None, _holds_combined(saved)):
            return cls.load(run_dir, backend=backend)
        cal = calibration_path(path)
        if trials is None and data is None and cal.is_file():
            trained_on = load_calibration(cal)[1].get("task")
            if trained_on not in (None, "synthetic"):
                raise ValueError(f"{path}: trained on {trained_on}, and its gate and limits are learnt from "
                                 f"those training users: give data=ROOT (and task=) or trials=")
        split = _split(trials, data, task, PROTOCOL_SPLIT)
        neural = _load_neural(path, backend, split.train[0].rate_hz).fit(fit_streams(split.train))
        if combined is not False:
            est: Estimator = make_estimator("combined", neural=neural)
            est.fit(fit_streams(split.train), weight_streams=fit_streams(split.val))  # type: ignore[call-arg]
            bound, limits = calibrate_bound(est, split, alpha), None
        else:
            est = neural
            bound, doc = load_calibration(cal) if cal.is_file() else (calibrate_bound(est, split, alpha), {})
            limits = calibration_limits(doc)
        pipe = cls(est, bound, limits or Limits.from_trials(split.train), rate_hz=split.train[0].rate_hz,
                   **kw)
        pipe.checkpoint = path / "best.pt" if path.is_dir() else path
        pipe.backend = backend
        return pipe

    # -- the live loop --------------------------------------------------------------------------------------
    def offer(self, packet: Packet, arrival_ns: int | None = None) -> str:
        """A received packet (sequence number = its tick index, send time, the frame's values): buffered
        for its tick, or refused. Returns "on_time", "late" or the reason it was refused (counted in
        ``stats``). ``arrival_ns``: when it arrived on the sender's time base (None: at its send time, i.e.
        no latency), for the network features."""
        arrival = packet.send_time_ns if arrival_ns is None else arrival_ns
        return self.receiver.handle_packet(packet, arrival)

    def receive(self, datagram: bytes, arrival_ns: int) -> str:
        """``offer`` for a raw datagram in tipcast's wire format (``runtime.packet``), checked against the
        key first."""
        return self.receiver.handle_datagram(datagram, arrival_ns)

    def tick(self) -> Tick:
        """The next tick: its packet if it arrived in time (else a lost tick), estimate, radius, command."""
        index = self.streaming.tick_index
        self.receiver.tick()
        s = self.streaming.last
        assert s is not None
        state = (STATES[int(s.state[0])], STATES[int(s.state[1])])
        return Tick(index, index / self.rate_hz, s.estimate, s.radius, s.command, state, s.received,
                    self.streaming.last_rejected)

    def prepare(self) -> None:
        """Optional, between ticks: precompute what the next tick may need (a network's forecast, the
        bound's online update), off the critical path. Changes no number."""
        self.receiver.prepare()

    def use_key(self, key: bytes | None, insecure: bool = False) -> None:
        """Check raw datagrams against ``key`` from now on (a transport's session key); starts a new
        stream. Without a key ``insecure=True`` must say that unauthenticated datagrams are accepted."""
        self.streaming.reset()
        self.receiver = Receiver(self.streaming, key=key, insecure=insecure)

    def reset(self) -> None:
        """Start a new stream at tick 0 (the bound's online state θ carries on, as a live receiver's)."""
        self.streaming.reset()
        self.receiver = Receiver(self.streaming, key=self.receiver.key, insecure=self.receiver.insecure)

    @property
    def stats(self) -> dict[str, Any]:
        """The receive counters (``ReceiverStats.as_dict``): on time, late, refused by reason, ..."""
        return self.receiver.stats.as_dict()

    @property
    def bound(self) -> ConformalBound:
        return self.safety.bound

    # -- persistence --------------------------------------------------------------------------------------
    def save(self, directory: str | Path) -> Path:
        """Write ``directory/pipeline.json`` (atomically) and, for a network, its checkpoint beside it."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        model_ref = MODEL_FILE
        if self.checkpoint is not None and self.checkpoint.parent.resolve() == directory.resolve():
            model_ref = self.checkpoint.name  # saved into its own run directory: refer to best.pt
        enc = Encoder(model_ref, self.backend)
        estimator = encode_estimator(self.estimator, enc)
        if enc.neural:
            if self.checkpoint is None:
                raise PersistError("Pipeline.save: the estimator runs a network that was not loaded from a "
                                   "checkpoint (build it with Pipeline.from_checkpoint)")
            if model_ref == MODEL_FILE:
                shutil.copyfile(self.checkpoint, directory / MODEL_FILE)
        doc = {"format": PIPELINE_FORMAT, "rate_hz": self.rate_hz, "adaptive": self.adaptive,
               "r_max": self.r_max, "capacity": self.capacity, "estimator": estimator,
               "bound": self.bound.to_dict(), "theta": self.bound.theta.tolist(),
               "limits": self.limits.to_dict(), "checkpoint": model_ref if enc.neural else None,
               "backend": self.backend}
        return write_json(doc, directory / PIPELINE_FILE)

    @classmethod
    def load(cls, directory: str | Path, backend: str | None = None, key: bytes | None = None) -> Pipeline:
        """The pipeline ``save`` wrote (``backend`` overrides the network's, e.g. "onnx")."""
        path = Path(directory) / PIPELINE_FILE
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise PersistError(f"{path}: not a readable pipeline file ({exc})") from None
        if not isinstance(doc, dict) or doc.get("format") != PIPELINE_FORMAT:
            raise PersistError(f"{path}: not a {PIPELINE_FORMAT} file")

        def load_neural(checkpoint: Path, saved_backend: str) -> Estimator:
            return _load_neural(checkpoint, backend or saved_backend)

        try:
            est = decode_estimator(doc["estimator"], Decoder(path.parent, load_neural))
            bound = bound_from_dict(doc["bound"], "bound")  # validated: tipcast.safety.calibration
            bound.theta = np.asarray(doc["theta"], float)
            pipe = cls(est, bound, limits_from_dict(doc["limits"], "limits"), adaptive=doc["adaptive"],
                       r_max=doc["r_max"], key=key, rate_hz=doc["rate_hz"], capacity=doc["capacity"])
        except (KeyError, TypeError, ValueError) as exc:
            raise PersistError(f"{path}: {type(exc).__name__}: {exc}") from None
        if doc.get("checkpoint"):
            pipe.checkpoint, pipe.backend = path.parent / doc["checkpoint"], backend or doc["backend"]
        return pipe


def _load_neural(checkpoint: Path, backend: str, rate_hz: float | None = None) -> Estimator:
    # local: a checkpoint needs torch (and maybe onnxruntime), which a classical pipeline never loads
    from tipcast.neural.checkpoint import check_rate, load_checkpoint, trained_rate
    from tipcast.runtime.export import load_neural_estimator

    if rate_hz is not None:  # a model at another rate than its own is silently wrong (windows in ticks)
        check_rate(checkpoint, trained_rate(load_checkpoint(checkpoint)), rate_hz,
                   "pass trials resampled to {hz} Hz (kinematics.recordings.resample)")
    return load_neural_estimator(checkpoint, backend=backend)


def _holds_combined(path: Path) -> bool | None:
    try:
        return json.loads(path.read_text())["estimator"].get("name") == "combined"
    except (OSError, ValueError, KeyError, AttributeError):
        return None  # unreadable: ``load`` will say why


def _split(trials: Sequence[Trial] | None, data: str | Path | None, task: str, users: UserSplit) -> Split:
    return split_by_user(list(trials) if trials is not None else load_or_synthesize(data, task), users)


__all__ = ["PIPELINE_FILE", "PIPELINE_FORMAT", "Pipeline", "Tick"]
