"""DDS test helpers: a loopback-only Cyclone configuration and a fresh ROS domain per test.

Cyclone reads ``CYCLONEDDS_URI`` when a process first joins a domain, so each test takes its own
``ROS_DOMAIN_ID`` (tests never share a domain with each other or with anything else on the machine), and the
configuration keeps every DDS packet on 127.0.0.1 (unicast discovery, no multicast).
"""

from __future__ import annotations

import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

OBSERVER = Path(__file__).with_name("ros_observer.py")
LOOPBACK_XML = """<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface address="{addr}"/>
</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery><Peers>{peers}</Peers>
<ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>30</MaxAutoParticipantIndex></Discovery>
</Domain></CycloneDDS>"""


def cyclone_xml(path: Path, addr: str = "127.0.0.1", peers: tuple[str, ...] = ("127.0.0.1",)) -> str:
    """Write a unicast-only Cyclone configuration bound to ``addr``; return its ``CYCLONEDDS_URI``."""
    path.write_text(LOOPBACK_XML.format(addr=addr, peers="".join(f'<Peer address="{p}"/>' for p in peers)))
    return path.as_uri()


def need_dds() -> None:
    pytest.importorskip("cyclonedds", reason="cyclonedds not installed (pip install tipcast[ros])")


@pytest.fixture
def dds_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """This process's and its children's environment: loopback Cyclone, a domain of its own."""
    need_dds()
    env = {"CYCLONEDDS_URI": cyclone_xml(tmp_path / "cyclone.xml"),
           "ROS_DOMAIN_ID": str(random.Random().randint(100, 220))}
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    return {**os.environ, **env}


def start_observer(env: dict[str, str], topic: str, seconds: float, idle: float = 0.0,
                   out: Path | None = None) -> subprocess.Popen:
    """The plain-cyclonedds observer in its own process (``-I``: no PYTHONPATH, so no tipcast from here);
    returns once it says it is subscribed."""
    cmd = [sys.executable, "-I", str(OBSERVER), "--topic", topic, "--seconds", str(seconds),
           "--idle", str(idle)] + ([] if out is None else ["--out", str(out)])
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    line = proc.stderr.readline()
    assert "observer ready" in line, f"observer did not start: {line}{proc.stderr.read()}"
    return proc
