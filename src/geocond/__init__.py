"""geocond: geometry conditioning of a frozen Qwen3.5 host for LIBERO-Spatial manipulation.

One module per concept of the study (docs/design.md's concept map names each one's home): the
conditions (``conditions``), the feature families and g_t (``features``), rotations and pose
layouts (``geometry``), the action layout and action frames (``actions``), what a policy reads
(``inputs``), every trained policy (``policies``), the evaluation experiments (``experiments``), the
episode record (``records``), and the packages ``sim``, ``data``, ``model``, ``train``,
``evaluate`` and ``analysis``.
"""

__version__ = "0.1.0"
