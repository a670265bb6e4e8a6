"""One cell's output file and its ``.partial`` records: the lock, the resume, the completion.

An evaluation appends each episode record to ``OUT.partial`` as soon as it is made and writes
``OUT`` only when the cell is complete. :class:`CellOutput` holds an exclusive, non-blocking lock
on the partial file while one evaluation runs, so a second run on the same ``--out`` stops at once
naming the file. A rerun reuses a partial record only if it was made with exactly the same
provenance (:func:`provenance_mismatch`: the cell's fields, :data:`geocond.records.CELL_FIELDS`
(the condition and the task), the policy's checkpoint hash, the initial states' source and the sim
and backbone settings) for an episode of the same identity (:data:`geocond.records.IDENTITY_FIELDS`:
experiment, seed, episode, variant); the others are rerun and the log says how many of each.

A last line cut off while being written (a kill, a full disk) is dropped with a warning; any other
unreadable line stops the evaluation naming the file and line (nothing is deleted).

Each episode's trajectory (:mod:`geocond.evaluate.trajectory_files`) goes to a chunk of its own in
``OUT.partial.traj/`` before its record is appended; the chunk holds a copy of the record. A
partial record is reused only with a chunk holding that very record (a kill between the two
writes, or a later run of the same episode with other settings, leaves none), so the completed
cell's ``.traj.npz`` has every episode's trajectory from the run that made its record.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
from collections import Counter
from pathlib import Path
from typing import Callable

from geocond.errors import GeocondError, InputError
from geocond.evaluate.trajectory_files import Trajectory, read_chunk, trajectory_path, write_chunk, write_trajectories
from geocond.files import check_output_folder, make_folders, open_appending, write_text
from geocond.records import CELL_FIELDS, PROVENANCE_FIELDS, EpisodeRecord, parse_line
from geocond.serialization import json_value


def _flat(value, prefix: str) -> dict[str, object]:
    """Nested settings as dotted keys ({"sim": {"max_steps": 10}} -> {"sim.max_steps": 10})."""
    if isinstance(value, dict) and value:
        out: dict[str, object] = {}
        for k, v in value.items():
            out.update(_flat(v, f"{prefix}.{k}"))
        return out
    return {prefix: value}


def provenance_mismatch(rec: EpisodeRecord, provenance: dict) -> str | None:
    """None when ``rec`` was made with ``provenance``; else the first field that differs, with
    both values ("eval_settings.sim.max_steps: 30 in the partial record, 10 now")."""
    absent = object()
    cell = rec.key_fields
    now = {**{k: provenance.get(k) for k in CELL_FIELDS},
           **{k: json_value(provenance[k]) if k in provenance else absent for k in PROVENANCE_FIELDS}}
    then = {**{k: cell[k] for k in CELL_FIELDS}, **{k: rec.extra.get(k, absent) for k in PROVENANCE_FIELDS}}

    def show(value) -> str:
        return "absent" if value is absent else json.dumps(value)

    for name in now:
        if now[name] == then[name]:
            continue
        if then[name] is absent:
            return f"{name}: absent in the partial record"
        if now[name] is absent:
            return f"{name}: {show(then[name])} in the partial record, absent now"
        a, b = _flat(then[name], name), _flat(now[name], name)
        for key in sorted(set(a) | set(b)):
            if a.get(key, absent) != b.get(key, absent):
                return f"{key}: {show(a.get(key, absent))} in the partial record, {show(b.get(key, absent))} now"
    return None


class CellOutput:
    """``with CellOutput(out) as cell:`` locks ``out + '.partial'`` (creating ``out``'s folder),
    reads its records into ``cell.partial_records``; ``cell.append(rec, trajectory)`` adds one,
    ``cell.complete(records, trajectories)`` writes ``out`` and its ``.traj.npz`` and removes the
    partial files. Unwritable places and a lock held by another process raise
    :class:`geocond.errors.GeocondError` naming the path."""

    def __init__(self, out_path, log: Callable[[str], None]):
        self.out = Path(out_path)
        self.partial = self.out.with_name(self.out.name + ".partial")
        self.chunks = self.out.with_name(self.out.name + ".partial.traj")
        self.trajectories_out = trajectory_path(self.out)
        self.log = log
        self.partial_records: list[EpisodeRecord] = []
        self.reused_trajectories: dict[tuple, Trajectory] = {}
        self._fh = None

    def __enter__(self) -> CellOutput:
        if self.out.is_dir():
            raise InputError(f"--out {self.out}: is a folder; expected the path of a .jsonl file")
        check_output_folder(self.out.parent, f"--out {self.out}: its folder")
        try:
            self.out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise InputError(f"--out {self.out}: cannot create the folder {self.out.parent}: "
                             f"{err.strerror or err}") from None
        self._fh = self._open_locked()
        try:
            self.partial_records = self._read()
        except BaseException:
            self._release()
            raise
        return self

    def _open_locked(self):
        while True:
            try:
                fh = open_appending(self.partial, "a+b", what="partial records")
            except OSError as err:
                raise InputError(f"--out {self.out}: cannot write {self.partial}: {err.strerror or err}") from None
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                fh.close()
                raise GeocondError(
                    f"{self.partial}: locked by another geocond evaluate writing the same --out; "
                    "wait for it to finish or stop it"
                ) from None
            # The file may have been completed and removed between open and lock: lock the new one.
            try:
                same = os.stat(self.partial).st_ino == os.fstat(fh.fileno()).st_ino
            except FileNotFoundError:
                same = False
            if same:
                return fh
            fh.close()

    def _read(self) -> list[EpisodeRecord]:
        self._fh.seek(0)
        data = self._fh.read()
        lines = data.split(b"\n")
        tail = lines.pop()  # b"" when the file ends with a newline
        records = []
        for lineno, line in enumerate(lines, 1):
            if line.strip():
                records.append(self._parse(line, lineno))
        if tail.strip():
            where = f"{self.partial}:{len(lines) + 1}"
            try:
                json.loads(tail)
            except (UnicodeDecodeError, json.JSONDecodeError):
                # Cut off while being written: nothing of it can be used, and appending after it
                # would corrupt the next record.
                self._fh.truncate(len(data) - len(tail))
                self.log(f"[evaluate] warning: {where}: dropped an incomplete last line ({len(tail)} bytes, "
                         "cut off while being written); that episode is rerun")
            else:
                records.append(self._parse(tail, len(lines) + 1))
                self._fh.write(b"\n")  # complete but unterminated: the next record starts a line
                self._fh.flush()
        elif tail:
            self._fh.truncate(len(data) - len(tail))
        return records

    def _parse(self, line: bytes, lineno: int) -> EpisodeRecord:
        try:
            return parse_line(line, f"{self.partial}:{lineno}")
        except InputError as err:
            raise InputError(f"{err}; the partial records of an interrupted run are kept: fix or delete that "
                             "line (or the file) to rerun its episode(s)") from None

    def reusable(self, provenance: dict, identities: list[tuple]) -> dict[tuple, EpisodeRecord]:
        """The partial records made with ``provenance`` for one of ``identities``, by identity;
        logs how many are reused and why the others are not."""
        wanted = set(identities)
        reused: dict[tuple, EpisodeRecord] = {}
        other_settings: Counter[str] = Counter()
        not_asked = without_trajectory = 0
        for rec in self.partial_records:
            mismatch = provenance_mismatch(rec, provenance)
            key = rec.identity
            if mismatch is not None:
                other_settings[mismatch] += 1
            elif key not in wanted:
                not_asked += 1
            elif (traj := self._chunk_of(rec)) is None:
                without_trajectory += 1
            else:
                reused[key] = rec
                self.reused_trajectories[key] = traj
        if self.partial_records:
            self.log(f"[evaluate] reused {len(reused)} of {len(wanted)} records from {self.partial}")
        if other_settings:
            why = "; ".join(f"{k} ({n})" if len(other_settings) > 1 else k for k, n in other_settings.items())
            self.log(f"[evaluate] discarded {sum(other_settings.values())} records made with other "
                     f"settings: {why}")
        if without_trajectory:
            self.log(f"[evaluate] discarded {without_trajectory} records without their trajectory in "
                     f"{self.chunks} (rerun so that every episode is replayable)")
        if not_asked:
            self.log(f"[evaluate] ignored {not_asked} partial records of episodes this run does not ask for")
        return reused

    def chunk_path(self, key: tuple) -> Path:
        """Where the trajectory chunk of the episode with identity ``key`` goes."""
        return self.chunks / (hashlib.sha256(json.dumps(list(key)).encode()).hexdigest()[:20] + ".npz")

    def _chunk_of(self, rec: EpisodeRecord) -> Trajectory | None:
        """The trajectory stored with this very record, or None (no chunk, or one of another run)."""
        path = self.chunk_path(rec.identity)
        if not path.is_file():
            return None
        try:
            stored, traj = read_chunk(path)
        except InputError as err:
            self.log(f"[evaluate] warning: {err}; that episode is rerun")
            return None
        return traj if stored == rec.to_json() else None

    def append(self, rec: EpisodeRecord, trajectory: Trajectory) -> None:
        """The trajectory's chunk first, then the record: a record in the partial file always has one."""
        try:
            make_folders(self.chunks.parent, self.chunks.name)  # a link there is refused
            write_chunk(self.chunk_path(rec.identity), rec.to_json(), trajectory)
        except OSError as err:
            raise InputError(f"--out {self.out}: cannot write the trajectory chunks in {self.chunks}: "
                             f"{err.strerror or err}") from None
        self._fh.write(rec.to_line().encode())
        self._fh.flush()

    def complete(self, records: list[EpisodeRecord], trajectories: list[Trajectory], keep_partial: bool = False) -> None:
        """Write the trajectories, then every record to ``out`` at once, and remove the partial files
        (``keep_partial``: later, with :meth:`discard_partial`; a job that writes several cells
        keeps them until its last cell is complete, since Snakemake deletes every output of a job
        that fails, and the partial records are then what a rerun continues from)."""
        if len(trajectories) != len(records):
            raise ValueError(f"{len(records)} records but {len(trajectories)} trajectories")
        write_trajectories(self.trajectories_out,
                           [(r.identity, t) for r, t in zip(records, trajectories)])
        write_text(self.out, "".join(r.to_line() for r in records))
        if not keep_partial:
            self.discard_partial()

    def discard_partial(self) -> None:
        """Remove the partial records and trajectory chunks (the cell's output is complete)."""
        self.partial.unlink(missing_ok=True)
        shutil.rmtree(self.chunks, ignore_errors=True)

    def _release(self) -> None:
        if self._fh is None:
            return
        try:
            # A run that stopped before its first record leaves no empty partial file behind.
            mine = os.fstat(self._fh.fileno())
            if mine.st_size == 0 and os.stat(self.partial).st_ino == mine.st_ino:
                self.partial.unlink()
                shutil.rmtree(self.chunks, ignore_errors=True)  # chunks whose records were never written
        except FileNotFoundError:
            pass
        finally:
            self._fh.close()  # releases the lock
            self._fh = None

    def __exit__(self, *exc) -> None:
        self._release()
