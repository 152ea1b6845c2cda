"""Output directories of the command line: one run per directory, never overwritten by another.

Every command that writes a directory (``quadjax reproduce``, ``sweep``, ``tune``, ``plot``) first
writes ``run.json`` into it: the command, a fingerprint of what determines the outputs (the
arguments, or the config's fingerprint) and those arguments. A later command into the same
directory is

* the same run (same command and fingerprint): it goes on (a sweep resumes, the others rewrite
  their own files);
* a different run: refused with a ``ValueError`` naming ``--out`` unless ``force``, which
  deletes the directory's contents first (and lists them on stderr), so that no file of the
  earlier run (a stale figure) remains; only when they are all the earlier run's (``run.json``'s
  ``"files"``, recorded when the run releases the directory): a file of someone else's beside
  them is refused, and nothing deleted; never a directory that is or holds one of the command's
  inputs (its config, the sweep it plots, a weights file);
* a non-empty directory without ``run.json`` (files no quadjax run wrote): refused, with or
  without ``force``, naming what it holds; a symlinked ``--out`` is judged by its target.

A path that is a file, or a directory that cannot be read or made, is refused (``ValueError``),
with or without ``force``. A sweep directory
written before ``run.json`` existed is recognised by its ``sweep.json`` (same fingerprint: resume).

One writer per directory: :func:`prepare` takes an advisory lock (``flock`` on ``.quadjax.lock``
in the directory, which names the holder's process id and command) and holds it until the process
ends or :func:`release`; a second process that prepares the same directory is refused with a
:class:`Busy` (a ``ValueError``: one line naming the directory and the holder, exit 2 on the
command line) before it changes anything. The lock file is the lock's, never a run's: it does not
make a directory non-empty, and ``force`` leaves it.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import pathlib
import shutil
import sys
import threading

from .version import __version__

__all__ = ["MANIFEST", "LOCK", "Busy", "fingerprint", "check_not_file", "check", "prepare", "read",
           "lock", "release", "release_all", "held"]

MANIFEST = "run.json"
#: the advisory lock file of a run directory (``flock``; its text names the holder)
LOCK = ".quadjax.lock"
_FILE_VERSION = 1
_HELD: dict = {}  # resolved directory -> open descriptor of its lock, held by this process
_CLAIMED: dict = {}  # resolved directory -> (its path, the claim's time in ns)
_HELD_LOCK = threading.Lock()
#: entries written this close before the claim still count as the run's (file-system clocks)
_CLOCK_SLACK_NS = 2_000_000_000


class Busy(ValueError):
    """Another process is writing the directory (it holds its lock)."""


def lock(out, command: str, option: str = "--out") -> None:
    """Take the directory's writer lock for this process (made if missing); re-entrant within
    the process. :class:`Busy` naming ``option``, the directory and the holder when another
    process holds it."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    key = str(out.resolve())
    with _HELD_LOCK:
        if key in _HELD:
            return
        fd = os.open(out / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.read(fd, 200).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise Busy(
                f"{option} {str(out)!r} is being written by {holder}; wait for it to finish, or "
                f"use another directory"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"process {os.getpid()} (`quadjax {command}`)\n".encode(), 0)
        _HELD[key] = fd


def release(out) -> None:
    """Give up this process's lock of ``out`` (nothing if it holds none), first recording in
    ``run.json`` what the run wrote (``"files"``: the directory's entries made or changed since
    it was claimed, with those recorded before), which is all that a later ``force`` removes."""
    key = str(pathlib.Path(out).resolve())
    with _HELD_LOCK:
        fd = _HELD.pop(key, None)
        claimed = _CLAIMED.pop(key, None)
    try:
        if claimed is not None:
            _record(*claimed)
    finally:
        if fd is not None:
            os.close(fd)  # closing the descriptor releases the flock


def held() -> frozenset:
    """The directories (resolved) this process holds."""
    with _HELD_LOCK:
        return frozenset(_HELD)


def release_all(keep=frozenset()) -> None:
    """:func:`release` every directory this process holds but those of ``keep`` (``held()``
    before a command: the command line releases what the command claimed, as it ends)."""
    with _HELD_LOCK:
        keys = [k for k in _HELD if k not in keep]
    for key in keys:
        release(key)


def _record(out: pathlib.Path, since_ns: int) -> None:
    manifest = out / MANIFEST
    try:
        data = json.loads(manifest.read_text())
        files = set(data.get("files", []))
        for e in _entries(out):
            if e.name == MANIFEST or e.lstat().st_mtime_ns >= since_ns - _CLOCK_SLACK_NS:
                files.add(e.name)
        data["files"] = sorted(files)
        tmp = out / f".{MANIFEST}.tmp"
        tmp.write_text(json.dumps(data, indent=2, default=str) + "\n")
        os.replace(tmp, manifest)
    except (OSError, ValueError):
        pass  # a directory removed or unreadable meanwhile: nothing to record


def _entries(out: pathlib.Path) -> list:
    """The directory's entries, less its lock file."""
    return [e for e in out.iterdir() if e.name != LOCK]


def fingerprint(arguments) -> str:
    """A short hash of JSON-able ``arguments`` (key order does not matter)."""
    text = json.dumps(arguments, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def read(out) -> dict | None:
    """The run a directory holds: its ``run.json``, or for a sweep written before it existed,
    ``{"command": "sweep", "fingerprint": ...}`` from ``sweep.json``; ``None`` if neither."""
    out = pathlib.Path(out)
    for name, legacy in ((MANIFEST, False), ("sweep.json", True)):
        path = out / name
        if path.is_file():
            try:
                data = json.loads(path.read_text())
            except (OSError, ValueError):
                return {"command": "?", "fingerprint": None, "arguments": {}}
            if legacy:
                return {
                    "command": "sweep",
                    "fingerprint": data.get("fingerprint"),
                    "arguments": data.get("config", {}),
                }
            return data
    return None


def check_not_file(out, option: str = "--out") -> pathlib.Path:
    """``out`` as a path; ``ValueError`` naming ``option`` if it exists and is not a directory."""
    if str(out) == "":
        raise ValueError(f"{option} is empty: give a directory")
    out = pathlib.Path(out)
    try:
        is_file = out.exists() and not out.is_dir()
    except OSError as e:  # a name too long, a loop of links: the path cannot be a directory
        shown = str(out) if len(str(out)) <= 80 else f"{str(out)[:60]}... ({len(str(out))} characters)"
        raise ValueError(f"{option} {shown!r} is not a usable path: {e.strerror or e}") from None
    if is_file:
        raise ValueError(f"{option} {str(out)!r} is a file, not a directory")
    return out


def _check_deletable(out: pathlib.Path, option: str):
    """Refuse to empty the root, the home directory, the working directory or one above it, or a
    git checkout: ``--force`` replaces a run, not a project."""
    real = out.resolve()
    cwd = pathlib.Path.cwd().resolve()
    home = pathlib.Path.home().resolve()
    if real in (pathlib.Path(real.anchor), home) or real == cwd or real in cwd.parents:
        raise ValueError(
            f"{option} {str(out)!r} is the working, home or root directory (or holds the working "
            "directory): --force would delete it; give a directory of its own"
        )
    if (real / ".git").exists():
        raise ValueError(f"{option} {str(out)!r} is a git checkout: --force would delete it")


def _empty(out: pathlib.Path):
    for entry in _entries(out):
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()


def _differs(old: dict, new: dict) -> str:
    a, b = old.get("arguments", {}), new.get("arguments", {})
    if not isinstance(a, dict) or not isinstance(b, dict):
        return ""
    keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    return ", ".join(keys)


def check(out, command: str, arguments: dict, *, force=False, option="--out", run_id=None,
          inputs=()):
    """Whether ``command`` with ``arguments`` may write ``out`` (see the module docstring), without
    writing anything: ``"new"`` (missing or empty), ``"same"`` (the same run), ``"replace"``
    (``force`` given for a different run); ``ValueError`` naming ``option`` otherwise. ``inputs``:
    the paths the command reads (a config, a sweep, a weights file), which ``force`` never
    deletes: an ``out`` that is or holds one is refused."""
    out = check_not_file(out, option)
    try:
        if not out.exists() or not _entries(out):
            return "new"
    except OSError as e:
        raise ValueError(f"{option} {str(out)!r} cannot be read: {e.strerror or e}") from None
    fp = fingerprint(arguments) if run_id is None else run_id
    new = {"command": command, "fingerprint": fp, "arguments": arguments}
    old = read(out)
    if old is not None and (old.get("command"), old.get("fingerprint")) == (
        command,
        new["fingerprint"],
    ):
        return "same"
    if not force:
        if old is None:
            what = "files of no quadjax run (no run.json)"
        elif old.get("command") != command:
            what = f"a run of `quadjax {old.get('command')}`"
        else:
            diff = _differs(old, new)
            what = f"a `quadjax {command}` run of a different config" + (
                f" (differs in {diff})" if diff else ""
            )
        raise ValueError(
            f"{option} {str(out)!r} holds {what}; use another directory, or --force to replace "
            "it (deletes its contents)"
        )
    _check_deletable(out, option)
    real = out.resolve()
    for path in inputs:
        if path is not None and (real == (p := pathlib.Path(path).resolve()) or real in p.parents):
            raise ValueError(
                f"{option} {str(out)!r} holds {str(path)!r}, an input of this command: --force "
                "would delete it; write to another directory"
            )
    foreign = []
    if old is not None and isinstance(old.get("files"), list):  # what the earlier run wrote
        ours = set(old["files"]) | {MANIFEST}
        foreign = sorted(e.name + ("/" if e.is_dir() else "") for e in _entries(out)
                         if e.name not in ours)
    if foreign:
        shown = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if len(foreign) > 5
                                          else "")
        raise ValueError(
            f"{option} {str(out)!r} holds, beside the earlier quadjax run, files it did not write: "
            f"{shown}; --force removes only a run's own files, so nothing was deleted: move them, "
            "or use another directory"
        )
    if old is None:  # no quadjax run wrote it: --force replaces a run, never someone's files
        names = sorted(e.name + ("/" if e.is_dir() else "") for e in _entries(out))
        shown = ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")
        where = f" (a link to {str(real)!r})" if out.is_symlink() else ""
        raise ValueError(
            f"{option} {str(out)!r}{where} holds files of no quadjax run (no run.json): {shown}; "
            "--force replaces only a quadjax run's directory, so nothing was deleted; use another "
            "directory"
        )
    return "replace"


def prepare(out, command: str, arguments: dict, *, force=False, option="--out", run_id=None,
            inputs=()):
    """Claim ``out`` for ``command`` (``check``, then empty it if it is replaced, then write
    ``run.json``); returns the ``check`` answer. Call it after every argument is validated and
    before anything else is written; it takes the directory's writer lock (:func:`lock`) first,
    so a second process writing it is refused (:class:`Busy`). ``run_id``: the run's fingerprint when it is not
    ``fingerprint(arguments)`` (a sweep's ``SweepConfig.fingerprint()``); ``inputs``: as for
    ``check``. A directory that cannot be made or written is a ``ValueError`` naming ``option``."""
    check(out, command, arguments, force=force, option=option, run_id=run_id, inputs=inputs)
    try:
        lock(out, command, option)  # Busy (a ValueError) passes through
    except OSError as e:
        raise ValueError(f"{option} {str(out)!r} cannot be written: {e.strerror or e}") from None
    # judged again under the lock: the directory may have changed while another writer held it
    state = check(out, command, arguments, force=force, option=option, run_id=run_id,
                  inputs=inputs)
    try:
        _claim(pathlib.Path(out), command, arguments, state, run_id)
        with _HELD_LOCK:
            key = str(pathlib.Path(out).resolve())
            _CLAIMED.setdefault(key, (pathlib.Path(out), _now_ns(pathlib.Path(out))))
    except OSError as e:
        raise ValueError(
            f"{option} {str(out)!r} cannot be written: {e.strerror or e}"
            + (f" ({e.filename})" if e.filename and str(e.filename) != str(out) else "")
        ) from None
    return state


def _now_ns(out: pathlib.Path) -> int:
    """The file system's clock now (the mtime of a file touched in ``out``)."""
    probe = out / f".{MANIFEST}.clock"
    probe.write_bytes(b"")
    try:
        return probe.stat().st_mtime_ns
    finally:
        probe.unlink(missing_ok=True)


def _claim(out, command, arguments, state, run_id):
    fp = fingerprint(arguments) if run_id is None else run_id
    if state == "replace":
        names = sorted(e.name + ("/" if e.is_dir() else "") for e in _entries(out))
        _empty(out)
        shown = ", ".join(names[:8]) + (f" and {len(names) - 8} more" if len(names) > 8 else "")
        print(f"quadjax {command}: --force: removed the earlier run's {len(names)} entries from "
              f"{str(out)!r}: {shown}", file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    if state != "same" or not (out / MANIFEST).is_file():

        manifest = dict(
            file_version=_FILE_VERSION,
            command=command,
            fingerprint=fp,
            arguments=arguments,
            quadjax_version=__version__,
        )
        tmp = out / f".{MANIFEST}.tmp"
        tmp.write_text(json.dumps(manifest, indent=2, default=str) + "\n")
        os.replace(tmp, out / MANIFEST)
    return state
