"""The LIBERO simulator: the task environment (``env``) and its control step (``control_step``),
the compiled-scene and render-mesh caches (``scene_cache``, ``render_meshes``), frame relabeling
(``frame``), object displacement (``displace``), the simulator's settings (``configuration``) and
LIBERO's set-up (``libero_setup``). The task stages live in :mod:`geocond.stages`.

Import submodules explicitly (``from geocond.sim.env import LiberoTaskEnv``); importing this
package does not import MuJoCo or LIBERO.
"""
