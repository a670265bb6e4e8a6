"""A task's compiled scene, cached on disk across processes.

robosuite builds a task's MJCF in Python and compiles it with ``mujoco.MjModel.from_xml_string``;
for a LIBERO-Spatial scene that compile (decoding ~190 MB of textures, building the meshes'
bounding-volume trees) is most of a simulator job's start-up. MuJoCo's own binary format (``.mjb``,
``mj_saveModel``: a full dump of the compiled model, data rather than code) loads the same model
several times faster. :class:`SceneCache` keeps one entry per scene:

* **Key**: SHA-256 over this entry format's version, MuJoCo's version, the machine's architecture,
  the XML text, and the path, size and modification time of every file the XML names (meshes,
  textures): a changed XML, MuJoCo or asset gets a new key, so an entry is never used for another
  scene. Stat rather than content: hashing ~80 MB of assets would cost what the cache saves.
* **Entry**: ``<key>.mjb``, the model as MuJoCo saves it, and ``<key>.json``, its header: this
  format, the key, MuJoCo's version, the model's size and SHA-256, and the XML MuJoCo saves of the
  compiled scene (``mj_saveLastXML``: what ``sim.model.get_xml()`` returns, e.g. a demo's
  ``model_file``). An entry whose format, key, version, size or SHA-256 does not match is refused
  (a corrupt, truncated, tampered or foreign file), and the scene is compiled anew and stored again.
  Each file is written to a temporary file and renamed, so concurrent jobs never read a partial one.
* **Folder**: ``$GEOCOND_SCENE_CACHE``, else ``scenes`` in geocond's cache folder ``$GEOCOND_CACHE``
  (default ``~/.cache/geocond``, beside the decimated meshes of :mod:`geocond.sim.render_meshes`);
  ``GEOCOND_SCENE_CACHE=off`` compiles every scene. An entry is ~285 MB for a LIBERO-Spatial task
  (its textures); delete the folder to reclaim it. A cache that cannot be written only costs time.
  Only the scene a task is built with goes through it (:class:`geocond.sim.env.LiberoTaskEnv`), not
  the per-demonstration scenes of ``load_model_xml``: one entry per task, not one per demonstration.

The loaded model equals the compiled one array by array (``tests/sim/test_sim_scene_cache.py`` checks
the states of a rollout are bit-identical), so records do not depend on whether the cache was warm.

:func:`compiling_through` routes robosuite's scene compiles (``MjSim.from_xml_string`` in
``robosuite.environments.base``) through a cache while a ``with`` block runs. Hit or miss, the sim is a
``SceneSim`` (:func:`scene_sim_class`), whose ``model.get_xml()`` is the XML saved right after the
compile (robosuite's own asks MuJoCo for the last XML this process parsed, which a hit never parses).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import platform
import re
import sys
import tempfile
import threading
from pathlib import Path
from typing import Callable

from geocond.files import cache_folder

CACHE_ENV = "GEOCOND_SCENE_CACHE"
FORMAT = "geocond-scene-1"  # this entry format; also part of every key
HEADER_SUFFIX, MODEL_SUFFIX = ".json", ".mjb"
_FILE_ATTR = re.compile(r'\bfile="([^"]*)"')
_ROUTE_LOCK = threading.RLock()


def default_folder() -> Path | None:
    """The cache folder the environment names (see the module docstring); None: caching is off."""
    value = os.environ.get(CACHE_ENV)
    if value is not None:
        return None if value.strip().lower() in ("", "off", "0", "none") else Path(value).expanduser()
    return cache_folder("scenes")


def scene_key(xml: str) -> str:
    """The SHA-256 naming ``xml``'s entry: format, MuJoCo, architecture, XML text and its files' stats."""
    import mujoco

    h = hashlib.sha256()
    for part in (FORMAT, mujoco.__version__, mujoco.mj_versionString(), platform.machine(), sys.byteorder):
        h.update(part.encode() + b"\0")
    h.update(xml.encode())
    for name in sorted(set(_FILE_ATTR.findall(xml))):
        try:
            st = os.stat(name)
            stamp = f"{name}\0{st.st_size}\0{st.st_mtime_ns}"
        except OSError:
            stamp = f"{name}\0missing"  # the compile will report it
        h.update(b"\0" + stamp.encode())
    return h.hexdigest()


def saved_xml(model) -> str:
    """MuJoCo's XML of ``model``, the last one this process compiled from XML (``mj_saveLastXML``)."""
    import mujoco

    with tempfile.TemporaryDirectory(prefix="geocond-scene-") as tmp:
        path = os.path.join(tmp, "model.xml")
        mujoco.mj_saveLastXML(path, model)
        return Path(path).read_text()


def compile_scene(xml: str):
    """``(model, saved XML)`` of ``xml``, compiled as robosuite compiles it."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(xml)
    return model, saved_xml(model)


def compile_scene_afresh(xml: str):
    """:func:`compile_scene` as a fresh process compiles it: MuJoCo's in-process asset cache
    emptied first. The model is the same either way, but a mesh the asset cache serves loses its
    ``content_type`` in the saved XML, and an entry's XML must be what a job without the cache saves."""
    import mujoco

    mujoco.mj_clearCache(mujoco.mj_getCache())
    return compile_scene(xml)


class SceneCache:
    """Compiled scenes in ``folder``, one entry per scene key; ``log`` gets one line per store or refusal."""

    def __init__(self, folder: str | os.PathLike, log: Callable[[str], None] | None = None):
        self.folder = Path(folder)
        self.log = log or (lambda s: print(s, file=sys.stderr, flush=True))

    def paths(self, key: str) -> tuple[Path, Path]:
        """``key``'s entry: the header (JSON) and the model (.mjb)."""
        return self.folder / f"{key}{HEADER_SUFFIX}", self.folder / f"{key}{MODEL_SUFFIX}"

    def compile(self, xml: str):
        """``(model, saved XML)`` of ``xml``: from its entry when one is valid, else compiled and stored."""
        key = scene_key(xml)
        found = self.load(key)
        if found is not None:
            return found
        model, text = compile_scene_afresh(xml)
        self.store(key, model, text)
        return model, text

    def load(self, key: str):
        """``(model, saved XML)`` from ``key``'s entry, or None when there is none or it is refused (logged)."""
        import mujoco

        header_path, model_path = self.paths(key)
        try:
            header = json.loads(header_path.read_bytes())
            before = os.stat(model_path)
            digest = _sha256_file(model_path)
        except (FileNotFoundError, NotADirectoryError):  # no entry (or no folder) yet
            return None
        except (OSError, ValueError) as err:
            return self._refused(header_path, f"unreadable: {err}")
        why = _header_problem(header, key, before.st_size, digest)
        if why is not None:
            return self._refused(header_path, why)
        try:
            model = mujoco.MjModel.from_binary_path(str(model_path))
        except ValueError as err:
            return self._refused(model_path, f"MuJoCo cannot load it: {err}")
        if _identity(os.stat(model_path)) != _identity(before):  # replaced while it was read
            return self._refused(model_path, "replaced while it was read")
        return model, header["xml"]

    def _refused(self, path: Path, why: str) -> None:
        self.log(f"[scene cache] {path}: refused ({why}); compiling the scene and storing it anew")
        return None

    def store(self, key: str, model, text: str) -> Path | None:
        """Write ``key``'s entry, each file atomically (the model first); returns the model's path,
        or None (logged) when the folder cannot take it: the job goes on uncached."""
        import mujoco
        import numpy as np

        mjb = np.empty(mujoco.mj_sizeModel(model), dtype=np.uint8)
        mujoco.mj_saveModel(model, None, mjb)
        header = {"format": FORMAT, "key": key, "mujoco": mujoco.__version__, "mjb_bytes": int(mjb.nbytes),
                  "mjb_sha256": hashlib.sha256(mjb).hexdigest(), "xml": text}
        header_path, model_path = self.paths(key)
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            _write_atomically(model_path, memoryview(mjb))
            _write_atomically(header_path, json.dumps(header, sort_keys=True).encode())
        except OSError as err:
            self.log(f"[scene cache] {self.folder}: cannot store the compiled scene ({err.strerror or err}); "
                     "going on without it")
            return None
        self.log(f"[scene cache] stored the compiled scene in {model_path} ({mjb.nbytes / 1e6:.0f} MB)")
        return model_path


def _header_problem(header, key: str, size: int, digest: str) -> str | None:
    """Why ``header`` does not describe ``key``'s model of ``size`` bytes and SHA-256 ``digest``; None: it does."""
    import mujoco

    if not isinstance(header, dict) or header.get("format") != FORMAT:
        return f"not a geocond scene header of format {FORMAT!r}"
    if header.get("key") != key:
        return f"it describes the scene of key {str(header.get('key'))[:12]}..., not {key[:12]}..."
    if header.get("mujoco") != mujoco.__version__:
        return f"written by MuJoCo {header.get('mujoco')}, this is {mujoco.__version__}"
    if not isinstance(header.get("xml"), str):
        return "no saved XML"
    if header.get("mjb_bytes") != size:
        return f"the model has {size} bytes, the header says {header.get('mjb_bytes')}"
    if header.get("mjb_sha256") != digest:
        return "the model's SHA-256 does not match its header"
    return None


def _sha256_file(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _identity(st: os.stat_result) -> tuple:
    return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns


def _write_atomically(path: Path, data) -> None:
    """``data`` into ``path`` by way of a temporary file beside it: readers see the old file or the new."""
    from geocond.files import write_bytes  # a fresh temporary, never a planted link

    write_bytes(path, data)


# ---------------------------------------------------------------------------------------------
# robosuite's compile, routed through a cache
# ---------------------------------------------------------------------------------------------
@functools.cache
def scene_sim_class():
    """``SceneSim``: robosuite's ``MjSim`` of a compiled (or cache-loaded) scene, whose
    ``model.get_xml()`` is the XML MuJoCo saved right after compiling it. Built on first use, so
    that importing this module imports no simulator."""
    from robosuite.utils import binding_utils

    class SceneModel(binding_utils.MjModel):
        def __init__(self, model, xml: str):
            super().__init__(model)
            self._saved_xml = xml

        def get_xml(self) -> str:
            return self._saved_xml

    class SceneSim(binding_utils.MjSim):
        cache: SceneCache | None = None  # the subclass compiling_through installs sets it

        def __init__(self, model, xml: str | None = None):
            if xml is None:  # robosuite's own constructor (a model it built itself)
                super().__init__(model)
                return
            self.model = SceneModel(model, xml)
            self.data = binding_utils.MjData(self.model)
            self._render_context_offscreen = None  # as MjSim.__init__

        @classmethod
        def from_xml_string(cls, xml: str):
            model, text = cls.cache.compile(xml) if cls.cache is not None else compile_scene(xml)
            return cls(model, text)

    return SceneSim


@contextlib.contextmanager
def compiling_through(cache: SceneCache | None | str = "default"):
    """While the block runs, robosuite environments compile their scenes through ``cache``
    (``"default"``: a :class:`SceneCache` in :func:`default_folder`, or none when that is off;
    None: compiled every time). One block at a time per process: robosuite's module is shared."""
    if cache == "default":
        folder = default_folder()
        cache = SceneCache(folder) if folder is not None else None
    from robosuite.environments import base

    with _ROUTE_LOCK:
        previous = base.MjSim
        base.MjSim = type("CachedSceneSim", (scene_sim_class(),), {"cache": cache})
        try:
            yield cache
        finally:
            base.MjSim = previous
