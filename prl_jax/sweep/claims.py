"""Claims: which process trains a group of a shared ``--out`` right now.

A claim is a small JSON file ``claims/<group id>.json`` -- ``{"owner": "host:pid",
"token": ..., "expires": unix time}`` -- created atomically (written aside, then
hard-linked into place), so of two processes that claim the same group at the same
instant exactly one gets it. The
holder refreshes it while it trains (``refresh``) and removes it once the group's record
is written (``release``). A claim whose holder is gone can be taken over: at once when
the holder was a process of this host that no longer runs, else when the claim has
expired (its holder stopped refreshing: a killed job on another machine). Whatever
launches groups -- the local sweep, or one job per group on a cluster -- claims a group
before it trains it and skips one that is held.
"""

from __future__ import annotations

import json
import os
import socket
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from ..errors import said
from ..results import atomic_write, create_exclusive, disk_full

#: seconds a claim lives without a refresh; holders refresh every TTL_S / 4
TTL_S = 120.0


@dataclass(frozen=True)
class Claim:
    path: Path
    token: str


def owner() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _read(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text())
        return data if isinstance(data, dict) else {}
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return {}  # torn or foreign: treated as a claim of nobody alive


def _alive(holder: dict, now: float) -> bool:
    """The holder of a claim may still be training: not expired, and, if it was a process
    of this host, still running."""
    if not isinstance(holder.get("expires"), (int, float)) or holder["expires"] < now:
        return False
    host, _, pid = str(holder.get("owner", "")).rpartition(":")
    if host == socket.gethostname() and pid.isdigit():
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
    return True


def _create(path: Path, ttl: float) -> Claim | None:
    """The claim file, whole or not at all, unless one exists (``results.create_exclusive``:
    two creators cannot both succeed, and no reader ever sees a half-written claim)."""
    token = uuid.uuid4().hex
    made = create_exclusive(path, json.dumps({"owner": owner(), "token": token, "expires": time.time() + ttl}))
    return Claim(path, token) if made else None


def try_claim(claims_dir: Path, name: str, ttl: float = TTL_S) -> Claim | None:
    """Claim ``name``, taking over a claim whose holder is gone; None while another
    holder is alive (or won the race for it)."""
    claims_dir.mkdir(parents=True, exist_ok=True)
    path = claims_dir / f"{name}.json"
    for _ in range(3):
        claim = _create(path, ttl)
        if claim is not None:
            return claim
        holder = _read(path)
        if holder is None:      # released between the two calls: try again
            continue
        if _alive(holder, time.time()):
            return None
        # the holder is gone: move its claim aside, if it is still the one judged dead
        aside = path.with_name(f"{path.name}.{uuid.uuid4().hex}.stale")
        try:
            os.rename(path, aside)
        except FileNotFoundError:
            continue
        if _read(aside) != holder:  # someone took it over meanwhile: put theirs back
            try:
                os.link(aside, path)
            except FileExistsError:
                pass
            aside.unlink(missing_ok=True)
            return None
        aside.unlink(missing_ok=True)
    return None


def holds(claim: Claim) -> bool:
    return (_read(claim.path) or {}).get("token") == claim.token


def refresh(claim: Claim, ttl: float = TTL_S) -> bool:
    """Push the claim's expiry ``ttl`` ahead (atomically); False if it is no longer ours
    (removed, or another process's claim is in its place). A file that cannot be read or
    written right now raises the OSError: not knowing is not losing it."""
    try:
        data = json.loads(claim.path.read_text())
    except (FileNotFoundError, ValueError):
        return False
    if not isinstance(data, dict) or data.get("token") != claim.token:
        return False
    # a full disk: the claim stands as it was, no temporary file left
    atomic_write(claim.path, json.dumps({"owner": owner(), "token": claim.token, "expires": time.time() + ttl}),
                 durable=False)
    return True


def refresh_held(mine: dict[str, Claim], failing: dict[str, float], say, now=time.monotonic) -> None:
    """Refresh every claim of ``mine`` (group id -> claim). One that fails to refresh (a
    shared file system that refuses or stalls a write for a moment) stays held and is tried
    again at the next call, said once; ``failing`` keeps when each began to fail. Only a
    full disk, or a claim gone unrefreshed for half its TTL (it could lapse), raises. A
    claim another process took over (this one stalled past its expiry) is said and
    dropped from ``mine``: both may then train the group, to the same record."""
    for gid, c in list(mine.items()):
        try:
            ours = refresh(c)
        except OSError as e:
            first = gid not in failing
            if disk_full(e) or now() - failing.setdefault(gid, now()) > TTL_S / 2:
                raise
            if first:
                say(f"claims: refreshing the claim of group {gid} failed ({said(e)}); trying again")
            continue
        failing.pop(gid, None)
        if not ours:
            del mine[gid]
            say(f"claims: the claim of group {gid} was taken over by another process (this one stalled past "
                f"its expiry); both may train it")


def release(claim: Claim) -> None:
    if holds(claim):
        claim.path.unlink(missing_ok=True)


def holder_of(claims_dir: Path, name: str) -> str | None:
    """The owner of a live claim of ``name``, or None."""
    h = _read(claims_dir / f"{name}.json")
    return str(h.get("owner")) if h and _alive(h, time.time()) else None
