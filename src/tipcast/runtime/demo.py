"""The loopback demo, in three parts (this module gathers their public names for ``tipcast demo``):

- ``runtime.loopback``: the socket harness (surgeon and network processes, the patient's tick loop);
- ``runtime.session``: the session (data, fitted estimator, channel trace, live run, offline scores,
  invariants and failures);
- ``runtime.output``: the summary text and the plot.

Threat model of the live path (also in ``tipcast demo --help``): any local process can send UDP datagrams
to the patient's port on 127.0.0.1. Every packet carries an HMAC-SHA256 tag under a key shared by the
surgeon and the patient (by default a fresh random key known only to the demo's own processes), and a
replay window accepts each sequence number once. The key protects *integrity* and *authenticity* (no one
without it can make the patient use a position, or alter one in flight) and, with the window, prevents
*replay*. It does not give *confidentiality* (payloads are plaintext; anyone who can read loopback traffic
sees the positions) nor protection from *denial of service* (a flood can fill the socket buffer and make
genuine packets be lost; those are counted, as kernel drops and sequence gaps, and the estimator
bridges them as any other loss). ``--insecure`` drops authentication: then any local process can inject
positions.
"""

from __future__ import annotations

from tipcast.runtime.loopback import LOOPBACK_MARGIN_S, DemoConfig, playout_delay, run_loopback
from tipcast.runtime.output import format_summary, plot_summary
from tipcast.runtime.session import DEFAULT_ESTIMATOR, failures, invariants, loopback_session

THREAT_MODEL = __doc__.split("Threat model of the live path (also in ``tipcast demo --help``): ", 1)[1]

__all__ = ["DEFAULT_ESTIMATOR", "LOOPBACK_MARGIN_S", "THREAT_MODEL", "DemoConfig", "failures",
           "format_summary", "invariants", "loopback_session", "playout_delay", "plot_summary",
           "run_loopback"]
