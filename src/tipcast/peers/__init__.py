"""Peers: the estimators a user would pick instead of tipcast's, behind tipcast's estimator interface.

An optional extra (``pip install 'tipcast[peers]'``: neuralforecast, filterpy) that the core never imports:
``tipcast.peers.nf`` (neuralforecast's Informer, NHITS, PatchTST, TiDE, TSMixer, trained as a user of that
library would) and ``tipcast.peers.kalman`` (filterpy's Kalman filter, Q and R on a grid scored on
validation user C). ``tipcast.peers.forecast`` is how a multi-step forecaster is run causally under packet
loss. ``make_peer(name)`` builds one by name; ``experiments/peers/run.py`` scores them on the protocol.
"""

from __future__ import annotations

from typing import Any

from tipcast.estimators.base import Estimator
from tipcast.peers.kalman import PeerKalman
from tipcast.peers.nf import MODELS, NFPeer  # neuralforecast itself is imported only when a model is built

#: every peer's registry name
NAMES = ("peer-kalman-cv", "peer-kalman-ca", "peer-nhits", "peer-patchtst", "peer-informer", "peer-tide",
         "peer-tsmixer")


def make_peer(peer: str, **params: Any) -> Estimator:
    """A fresh (unfitted) peer by registry name, e.g. ``make_peer("peer-nhits", max_steps=800)`` (``name=``
    among ``params`` renames it, e.g. for a variant)."""
    if peer in ("peer-kalman-cv", "peer-kalman-ca"):
        return PeerKalman(order=2 if peer.endswith("cv") else 3, **params)
    if peer not in MODELS:
        raise KeyError(f"unknown peer {peer!r}; expected one of {', '.join(NAMES)}")
    return NFPeer(MODELS[peer], **params)


__all__ = ["NAMES", "NFPeer", "PeerKalman", "make_peer"]
