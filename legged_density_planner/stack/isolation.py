"""Runs that cannot hear each other: the DDS scope of one ``legged-nav run``.

* **One process** (the default bringup): ``ROS_AUTOMATIC_DISCOVERY_RANGE=OFF``, so its
  nodes talk inside the process and nothing else on the machine or the network discovers
  them (``visible=True`` keeps the environment's settings, for RViz).
* **Several processes** (``--processes``): discovery ``LOCALHOST`` and a ROS domain id of the
  run's own, leased from :data:`LEASE_DIR`: domain d is the run's while it holds an
  exclusive ``flock`` on ``LEASE_DIR/d.lock``; the kernel drops the lock when the run's
  process ends, however it ends, so concurrent runs never share a domain and a crashed
  run leaves nothing to clean up. Domain 0 (every ROS tool's default) is never leased.

The environment is changed for the run and restored after it (child processes inherit it).
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

DISCOVERY = "ROS_AUTOMATIC_DISCOVERY_RANGE"
DOMAIN = "ROS_DOMAIN_ID"
LEASE_DIR = Path(tempfile.gettempdir()) / "legged_nav_domains"
DOMAINS = range(1, 101)      # Fast DDS's port mapping allows 0-232 with LOCALHOST discovery


@dataclass
class Scope:
    """The DDS scope a run got: discovery range, domain id, and a one-line description."""

    discovery: str
    domain: int | None
    text: str


class DomainLease:
    """An exclusive lease on one ROS domain id on this machine (see the module docstring)."""

    def __init__(self, domains=DOMAINS, lease_dir: Path = LEASE_DIR):
        lease_dir.mkdir(parents=True, exist_ok=True)
        self.domain, self._fd = None, None
        for domain in domains:
            fd = os.open(lease_dir / f"{domain}.lock", os.O_CREAT | os.O_RDWR, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                continue
            self.domain, self._fd = domain, fd
            return
        raise RuntimeError(f"every ROS domain id of {domains.start}-{domains.stop - 1} is leased by a run "
                           f"on this machine ({lease_dir}): wait for one to end")

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


@contextmanager
def run_scope(processes: bool, visible: bool = False, domain: int | None = None):
    """The environment of one run (module docstring); yields its :class:`Scope`.
    ``domain``: this id instead of a leased one (the caller answers for its uniqueness)."""
    saved = {k: os.environ.get(k) for k in (DISCOVERY, DOMAIN)}
    lease = None
    try:
        if processes:
            if domain is None:
                lease = DomainLease()
                domain = lease.domain
            os.environ[DISCOVERY] = "LOCALHOST"
            os.environ[DOMAIN] = str(domain)
            scope = Scope("LOCALHOST", domain, f"ROS domain {domain} (its own on this machine), discovery LOCALHOST")
        elif visible:
            text = os.environ.get(DOMAIN, "") or "0"
            scope = Scope(os.environ.get(DISCOVERY, "SUBNET"), int(text) if text.isdigit() else None,
                          f"visible: the environment's discovery range and domain ({DOMAIN}={text})")
        else:
            os.environ[DISCOVERY] = "OFF"
            scope = Scope("OFF", None, "one process, discovery OFF: nothing outside this process hears it "
                                       "(--visible for RViz)")
        yield scope
    finally:
        if lease is not None:
            lease.release()
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
