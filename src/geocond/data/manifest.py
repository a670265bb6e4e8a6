"""Split manifest: training demos and held-out initial states per task, with SHA-256 provenance.

JSON layout (``version`` 1)::

    {"version": 1, "seed": S, "n_train": N, "n_heldout": M,
     "files": [{"path": "<as given>", "sha256": "...", "size": bytes, "task": t,
                "num_demos": k, "ours": bool, "produced_by": {package: version}}],
     "tasks": {"<t>": {"file": "<path>", "instruction": "...",
                        "train_demos": [demo_N indices], "train_init_states": [ids or null],
                        "heldout_init_states": [ids], "n_init_states": 50}},
     "packages": {package: version at manifest time}, "notes": [...]}

Selection: for task t, ``rng = numpy.random.default_rng([seed, t])``; training demos are
``sorted(rng.choice(demo ids, N, replace=False))``; held-out initial states are then drawn from
the benchmark's initial states of that task minus the init states of the selected training
demos, ``sorted(rng.choice(candidates, M, replace=False))``.

Official LIBERO files do not record which benchmark initial state a demo started from (their
demos were collected from separately sampled layouts, and the benchmark's ``.pruned_init``
states were generated apart from them), so their training demos have ``init_state_id`` null
and exclude nothing; the manifest says so in ``notes``. The experiments that start from training
(the fit check, the frame diagnostic) never need those ids: they start from each demo's own first
simulator state (:func:`initial_states`, ``source="train"``).

Every reader goes through :func:`load_manifest`, which checks the fields before anything is read
(a listed file needs ``path`` and ``sha256``; a task needs ``heldout_init_states``, and one with
``train_demos`` also ``file``; ``train_init_states`` has one entry per training demo) and that each
task's held-out states are disjoint from its training demos' initial states (``train_init_states``):
a manifest that would evaluate training states as held-out is refused, naming the file, the task
and the shared states. Every state id lies in ``0..n_init_states-1`` (the task's ``n_init_states``;
LIBERO-Spatial's 50 where a manifest lacks it). :func:`verify_manifest` also reads the training
demos' ``init_state_id`` and the file's number of initial states from the demo files themselves
(h5py attributes only) and refuses a manifest whose ``train_init_states`` or ``n_init_states``
disagree with them, so nulling the recorded states does not hide an overlap, nor a raised
``n_init_states`` a state the benchmark does not have.

Paths are stored as given (relative paths are relative to the working directory, or to
``--root`` at verification). Verification fails on a changed or missing listed file and on an
*extra* ``.hdf5`` in any folder that holds a listed file, unless geocond's own demo writer made that
file (a larger earlier run leaves the demos of tasks it no longer uses; nothing reads them).

Official data is pinned by a lock file (:func:`check_demo_lock`, ``config/official-demos.lock.json``
in the workflow): the first verification of a user's official files writes their names, sizes and
SHA-256 to it, to be committed and shared; every later run checks the files against it, and a
deliberate change takes ``geocond manifest lock --update``. The LIBERO release publishes no
checksums we could find (its zip files are served from a Box share without any), so the first
verification is the anchor.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from geocond.data.hdf5 import LIBERO_SPATIAL_N_INIT_STATES, package_versions, read_info
from geocond.errors import InputError
from geocond.files import write_text
from geocond.hashing import sha256_file

MANIFEST_VERSION = 1


def make_manifest(
    demo_paths: list[str | Path],
    n_train: int,
    n_heldout: int,
    seed: int,
    out: str | Path | None = None,
) -> dict:
    """Build (and, with ``out``, write) a split manifest from demonstration files."""
    if n_train < 0 or n_heldout < 0:
        raise InputError(f"manifest: n_train and n_heldout must be >= 0, got {n_train}, {n_heldout}")
    if not _is_id(seed):  # numpy's default_rng takes no negative seed
        raise InputError(f"manifest: --seed {seed}: expected a whole number >= 0 (the split's seed)")
    files, tasks, notes = [], {}, []
    seen_paths = set()
    for p in demo_paths:
        p = str(p)
        if Path(p).resolve() in seen_paths:
            raise InputError(f"{p}: listed twice")
        seen_paths.add(Path(p).resolve())
        info = read_info(p)
        t = info.task_id
        if str(t) in tasks:
            raise InputError(f"{p}: task {t} already given by {tasks[str(t)]['file']}; one file per task")
        if len(info.demo_ids) < n_train:
            raise InputError(f"{p}: task {t} has {len(info.demo_ids)} demos, --n-train asks for {n_train}")
        rng = np.random.default_rng([int(seed), int(t)])
        train = sorted(int(i) for i in rng.choice(info.demo_ids, size=n_train, replace=False))
        train_init = [info.init_state_ids[i] for i in train]
        used = {i for i in train_init if i is not None}
        if any(i is None for i in train_init):
            notes.append(
                f"task {t} ({p}): training demos carry no init_state_id (official LIBERO file); "
                "held-out states are drawn from all benchmark initial states"
            )
        candidates = [i for i in range(info.n_init_states) if i not in used]
        if len(candidates) < n_heldout:
            raise InputError(
                f"{p}: task {t} has {len(candidates)} initial states not used by training demos, "
                f"--n-heldout asks for {n_heldout}"
            )
        heldout = sorted(int(i) for i in rng.choice(candidates, size=n_heldout, replace=False))
        files.append(
            {
                "path": Path(p).as_posix(),
                "sha256": sha256_file(p),
                "size": Path(p).stat().st_size,
                "task": t,
                "num_demos": len(info.demo_ids),
                "ours": info.ours,
                "produced_by": info.versions or "unknown (not recorded in the file)",
            }
        )
        tasks[str(t)] = {
            "file": Path(p).as_posix(),
            "instruction": info.instruction,
            "train_demos": train,
            "train_init_states": train_init,
            "heldout_init_states": heldout,
            "n_init_states": info.n_init_states,
        }
    manifest = {
        "version": MANIFEST_VERSION,
        "seed": int(seed),
        "n_train": int(n_train),
        "n_heldout": int(n_heldout),
        "files": files,
        "tasks": dict(sorted(tasks.items(), key=lambda kv: int(kv[0]))),
        "packages": package_versions(),
        "notes": notes,
    }
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        write_text(out, json.dumps(manifest, indent=2) + "\n")
    return manifest


def load_manifest(path: str | Path) -> dict:
    """Read a manifest and check it (:func:`check_manifest`); every reader of a manifest uses this."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: manifest not found")
    try:
        m = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise InputError(f"{path}: not valid JSON ({err})") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: manifest not readable ({err})") from None
    check_manifest(m, path)
    return m


REMAKE = ("remake it with geocond manifest make (in the workflow: delete {path}; the next run makes a new "
          "one and redoes everything downstream of it)")


def _is_id(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def check_manifest(m, path: str | Path = "manifest") -> None:
    """InputError unless ``m`` has the fields its readers use, each of the right type, and every task's
    held-out initial states are disjoint from its training demos' initial states."""
    remake = REMAKE.format(path=path)
    if not isinstance(m, dict):
        raise InputError(f"{path}: expected a JSON object, got {type(m).__name__}")
    for key in ("version", "files", "tasks"):
        if key not in m:
            raise InputError(f"{path}: missing field {key!r}")
    if m["version"] != MANIFEST_VERSION:
        raise InputError(f"{path}: field 'version' is {m['version']!r}, expected {MANIFEST_VERSION}")
    if not isinstance(m["files"], list):
        raise InputError(f"{path}: field 'files' must be a list of file entries, got {type(m['files']).__name__}")
    if not isinstance(m["tasks"], dict):
        raise InputError(f"{path}: field 'tasks' must be an object {{task: entry}}, got {type(m['tasks']).__name__}")
    for i, entry in enumerate(m["files"]):
        where = f"files[{i}]"
        if not isinstance(entry, dict):
            raise InputError(f"{path}: entry {where} must be an object, got {type(entry).__name__}; {remake}")
        if isinstance(entry.get("path"), str):
            where += f" ({entry['path']})"
        for field in ("path", "sha256"):
            if field not in entry:
                raise InputError(f"{path}: entry {where} lacks field {field!r} (every listed file needs 'path' "
                                 f"and 'sha256'); {remake}")
            if not isinstance(entry[field], str):
                raise InputError(f"{path}: entry {where}: field {field!r} must be a string, got {entry[field]!r}")
        sha = entry["sha256"]
        if len(sha) != 64 or any(c not in "0123456789abcdef" for c in sha):
            raise InputError(f"{path}: entry {where}: field 'sha256' is {sha!r}, not a SHA-256 (64 hex digits)")
    for t, split in m["tasks"].items():
        where = f"tasks[{t!r}]"
        if not str(t).isdigit():
            raise InputError(f"{path}: entry {where}: a task key must be a task index (0, 1, ...)")
        if not isinstance(split, dict):
            raise InputError(f"{path}: entry {where} must be an object, got {type(split).__name__}; {remake}")
        if "heldout_init_states" not in split:
            raise InputError(f"{path}: entry {where} lacks field 'heldout_init_states'; {remake}")
        heldout = split["heldout_init_states"]
        if not isinstance(heldout, list) or not all(_is_id(s) for s in heldout):
            raise InputError(f"{path}: entry {where}: field 'heldout_init_states' must be a list of initial-state "
                             f"ids (integers >= 0), got {heldout!r}")
        if len(set(heldout)) != len(heldout):
            twice = sorted({s for s in heldout if heldout.count(s) > 1})
            raise InputError(f"{path}: entry {where}: held-out initial states {twice} are listed more than once")
        demos = split.get("train_demos", [])
        if not isinstance(demos, list) or not all(_is_id(d) for d in demos):
            raise InputError(f"{path}: entry {where}: field 'train_demos' must be a list of demo indices, got {demos!r}")
        if demos and not isinstance(split.get("file"), str):
            raise InputError(f"{path}: entry {where} lists training demos but lacks field 'file' (their demo "
                             f"file, as given to manifest make); {remake}")
        train_init = split.get("train_init_states", [])
        if not isinstance(train_init, list) or not all(s is None or _is_id(s) for s in train_init):
            raise InputError(f"{path}: entry {where}: field 'train_init_states' must be a list of initial-state "
                             f"ids or null, got {train_init!r}")
        if "train_demos" in split and "train_init_states" in split and len(train_init) != len(demos):
            raise InputError(f"{path}: entry {where}: {len(demos)} train_demos but {len(train_init)} "
                             "train_init_states (one per training demo, null when unknown)")
        n_states = split.get("n_init_states", LIBERO_SPATIAL_N_INIT_STATES)
        if not _is_id(n_states) or n_states < 1:
            raise InputError(f"{path}: entry {where}: field 'n_init_states' must be a whole number >= 1, got "
                             f"{n_states!r}; {remake}")
        for field, ids in (("heldout_init_states", heldout), ("train_init_states", train_init)):
            outside = sorted({s for s in ids if s is not None and s >= n_states})
            if outside:
                raise InputError(f"{path}: entry {where}: field '{field}' holds {outside}, outside the task's initial "
                                 f"states 0..{n_states - 1} (n_init_states {n_states}); {remake}")
        overlap = sorted(set(heldout) & {s for s in train_init if s is not None})
        if overlap:
            raise InputError(
                f"{path}: task {t}: held-out initial states {overlap} are also initial states of its training "
                f"demos (train_init_states {train_init}, heldout_init_states {heldout}); held-out states must be "
                f"disjoint from the training states, or the evaluation reports training states as held-out; "
                f"{remake}")


def _resolve(p: str, root: str | Path | None) -> Path:
    q = Path(p)
    return q if q.is_absolute() or root is None else Path(root) / q


def verify_manifest(path: str | Path, root: str | Path | None = None) -> None:
    """Raise InputError when a listed file is missing or changed, or an unlisted .hdf5 sits
    beside the listed ones. Returns None when everything matches."""
    m = load_manifest(path)
    listed = set()
    folders = set()
    for entry in m["files"]:
        f = _resolve(entry["path"], root)
        listed.add(f.resolve())
        folders.add(f.resolve().parent)
        if not f.is_file():
            raise InputError(
                f"{path}: listed file {f} is missing (expected sha256 {entry['sha256']}, found none)"
            )
        actual = sha256_file(f)
        if actual != entry["sha256"]:
            raise InputError(
                f"{path}: file {f} changed: manifest sha256 {entry['sha256']}, file sha256 {actual}"
            )
    for folder in sorted(folders):
        for extra in sorted(folder.glob("*.hdf5")):
            if extra.resolve() not in listed and not _made_by_geocond(extra):
                raise InputError(
                    f"{path}: extra file {extra} in demos folder {folder} is not listed "
                    f"(manifest sha256 none, file sha256 {sha256_file(extra)})"
                )
    for t, split in sorted(m["tasks"].items(), key=lambda kv: int(kv[0])):
        demos = split.get("train_demos", [])
        if isinstance(split.get("file"), str) and _resolve(split["file"], root).resolve() in listed:
            f = _resolve(split["file"], root)
            stated, actual = split.get("n_init_states", LIBERO_SPATIAL_N_INIT_STATES), _n_init_states(f)
            if stated != actual:
                raise InputError(f"{path}: task {t}: field 'n_init_states' is {stated} but {f} has {actual} initial "
                                 f"states; {REMAKE.format(path=path)}")
        if not demos:
            continue
        f = _resolve(split["file"], root)
        if f.resolve() not in listed:
            raise InputError(f"{path}: task {t}: its demo file {split['file']} is not among the listed files "
                             f"(so no sha256 pins it); {REMAKE.format(path=path)}")
        recorded = _init_state_ids(f, demos)
        shared = {d: r for d, r in zip(demos, recorded) if r is not None and r in split["heldout_init_states"]}
        if shared:
            raise InputError(
                f"{path}: task {t}: held-out initial states {sorted(shared.values())} are the initial states of "
                f"training demos in {f} ({', '.join(f'demo_{d} started from {r}' for d, r in shared.items())}); "
                f"held-out states must be disjoint from the training states; {REMAKE.format(path=path)}")
        stated = split.get("train_init_states", [None] * len(demos))
        if recorded != stated:
            differ = [f"demo_{d}: {s} in the manifest, {r} in the file"
                      for d, s, r in zip(demos, stated, recorded) if s != r]
            raise InputError(f"{path}: task {t}: train_init_states disagree with the init_state_id of the training "
                             f"demos in {f} ({'; '.join(differ)}); {REMAKE.format(path=path)}")


def _init_state_ids(path: Path, demos: list[int]) -> list[int | None]:
    """The ``init_state_id`` attr of ``data/demo_<d>`` for each of ``demos`` (None where the demo has
    none: official files); attributes only, without the task lookup of :func:`read_info`."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            out = []
            for d in demos:
                name = f"data/demo_{d}"
                if name not in f:
                    raise InputError(f"{path}: training demo {name} listed by the manifest is not in the file")
                attrs = f[name].attrs
                out.append(int(attrs["init_state_id"]) if "init_state_id" in attrs else None)
            return out
    except OSError as err:
        raise InputError(f"{path}: not a readable HDF5 file ({err})") from None


def _n_init_states(path: Path) -> int:
    """The benchmark initial states of a demo file's task, as :func:`geocond.data.hdf5.read_info`
    reads them (our files record them; official ones are LIBERO-Spatial's 50)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            attrs = f["data"].attrs if "data" in f else {}
            return int(attrs.get("geocond_n_init_states", LIBERO_SPATIAL_N_INIT_STATES))
    except OSError as err:
        raise InputError(f"{path}: not a readable HDF5 file ({err})") from None


def _made_by_geocond(path: Path) -> bool:
    try:
        return bool(read_info(path).ours)
    except InputError:
        return False


LOCK_VERSION = 1
UPDATE_LOCK = "geocond manifest lock --demos {demos} --lock {lock} --update"


def _lock_entries(demo_paths) -> dict[str, dict]:
    entries = {}
    for p in sorted(Path(p) for p in demo_paths):
        if p.name in entries:
            raise InputError(f"{p}: two demo files named {p.name!r}; a lock identifies files by name")
        entries[p.name] = {"size": p.stat().st_size, "sha256": sha256_file(p)}
    return entries


def write_demo_lock(lock: str | Path, demo_paths) -> dict:
    """Pin ``demo_paths`` (by file name, size and SHA-256) in the lock file ``lock``."""
    content = {"version": LOCK_VERSION, "files": _lock_entries(demo_paths)}
    lock = Path(lock)
    lock.parent.mkdir(parents=True, exist_ok=True)
    write_text(lock, json.dumps(content, indent=2, sort_keys=True) + "\n")
    return content


def check_demo_lock(lock: str | Path, demo_paths, create: bool = True) -> str:
    """Check demonstration files against a lock file: ``"created"`` when there was none (and
    ``create``), ``"verified"`` when every file matches; InputError on a changed, missing or extra
    file, naming it and the command that accepts a deliberate change."""
    lock, demo_paths = Path(lock), [Path(p) for p in demo_paths]
    if not lock.is_file():
        if not create:
            raise InputError(f"{lock}: demo lock file not found")
        write_demo_lock(lock, demo_paths)
        return "created"
    try:
        pinned = json.loads(lock.read_text())
        files = pinned["files"]
        if pinned.get("version") != LOCK_VERSION or not isinstance(files, dict):
            raise TypeError(f"expected version {LOCK_VERSION} and a 'files' object")
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise InputError(f"{lock}: not a demo lock file ({err})") from None
    folder = demo_paths[0].parent if demo_paths else Path(".")
    accept = UPDATE_LOCK.format(demos=f"{folder}/*.hdf5", lock=lock)
    by_name = {p.name: p for p in demo_paths}
    for name in sorted(set(files) - set(by_name)):
        raise InputError(f"{lock}: pinned demo file {name} is missing from {folder}. If that is deliberate, "
                         f"accept the new set of files with: {accept}")
    for name in sorted(set(by_name) - set(files)):
        raise InputError(f"{lock}: demo file {by_name[name]} is not pinned (an extra file). If that is "
                         f"deliberate, accept the new set of files with: {accept}")
    for name, p in sorted(by_name.items()):
        actual = sha256_file(p)
        if actual != files[name].get("sha256"):
            raise InputError(f"{lock}: demo file {p} changed (pinned sha256 {files[name].get('sha256')}, file "
                             f"sha256 {actual}). If that is deliberate, accept it with: {accept}")
    return "verified"


def check_demos_before_work(manifest: str | Path, official_demos=None, lock: str | Path | None = None) -> list[str]:
    """The workflow's check at start, before any job: the official files against their lock, and the
    files of an existing manifest against it. Returns what was checked; raises InputError."""
    done = []
    if official_demos is not None and lock is not None and Path(lock).is_file():
        check_demo_lock(lock, official_demos, create=False)
        done.append(f"official demos match {lock}")
    if Path(manifest).is_file():
        try:
            verify_manifest(manifest)
        except InputError as err:
            raise InputError(f"{err}. Nothing was run. If the change is deliberate, delete {manifest}; the next "
                             "run makes a new manifest from the files as they are and redoes everything "
                             "downstream of it") from None
        done.append(f"demos match {manifest}")
    return done


def training_split(manifest: dict, task: int) -> dict:
    """The manifest's entry for one task (KeyError-free, InputError on absence)."""
    try:
        return manifest["tasks"][str(int(task))]
    except KeyError:
        raise InputError(f"manifest: no entry for task {task} (has {sorted(manifest['tasks'])})") from None


# ``init_states_from`` of the experiments that start from training (fit, frame): each rollout starts
# at the first simulator state of one of the task's training demonstrations (its ``states[0]``).
TRAIN_DEMOS = "train_demos"


def initial_states(manifest: dict, task: int, source: str, n: int | None = None) -> tuple[list[int], str | None]:
    """Where a cell's rollouts start, and where that came from.

    ``source="heldout"``: the task's held-out benchmark initial-state ids (the first ``n``, or all),
    and None. ``source="train"``: the first ``n`` training demonstrations of the task (their
    ``demo_N`` indices in the task's file, ``train_demos`` in manifest order), and
    :data:`TRAIN_DEMOS`: each rollout starts from that demo's own first simulator state
    (:func:`geocond.evaluate.episode.load_demo_starts`), for official and scripted files alike."""
    split = training_split(manifest, task)
    if source == "heldout":
        return [int(s) for s in split["heldout_init_states"][:n]], None
    if source != "train":
        raise InputError(f"initial states: source {source!r}; expected 'heldout' or 'train'")
    if n is None or n < 1:
        raise InputError(f"initial states from training: the number of states must be >= 1, got {n}")
    demos = [int(i) for i in split.get("train_demos", [])]
    if len(demos) < n:
        raise InputError(f"manifest: task {task} has {len(demos)} training demos ({demos}); {n} asked for")
    return demos[:n], TRAIN_DEMOS
