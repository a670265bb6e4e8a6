"""LIBERO simulator wrapper: environment, stages, frame relabeling, displacement.

Import submodules explicitly (``from geocond.sim.env import LiberoTaskEnv``); importing this
package does not import MuJoCo or LIBERO.
"""
