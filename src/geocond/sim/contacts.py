"""robosuite's contact test with the same answers, on geom ids instead of names.

LIBERO decides success (``On``: one object on another) with robosuite's
``MujocoEnv.check_contact(geoms_1, geoms_2)``, which walks every active contact in Python and looks
up both geoms' names four times each: ~0.9 ms a control step in LIBERO-Spatial's scenes (~150
contacts), about 6% of an evaluation job. :class:`ContactCheck` answers the same question with two
array lookups: a geom group becomes the ids whose name (``geom_id2name``, unnamed geoms ``None``, as
robosuite's table has them) is in the group, once per model and group; then any active contact
whose pair is in (group 1, group 2) in either order. It returns exactly robosuite's boolean for
every contact set, so success, and with it every episode's end, is unchanged
(``tests/sim/test_sim_contacts.py`` checks both against robosuite over rollouts).

Installed on the environment instance (:func:`install`), so LIBERO's object states, which call
``env.check_contact``, use it; LIBERO and robosuite stay as installed.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class ContactCheck:
    """``check_contact(geoms_1, geoms_2=None)`` of one robosuite environment, as robosuite defines it:
    a geom name, a list of names or a ``MujocoModel`` (its ``contact_geoms``) each; ``geoms_2=None``
    means any other geom."""

    def __init__(self, env: Any):
        from robosuite.models.base import MujocoModel

        self.env = env
        self._model_type = MujocoModel
        self._model = None
        self._ids_of_name: dict[str | None, list[int]] = {}
        self._group_ids: dict[tuple, np.ndarray] = {}

    def __call__(self, geoms_1, geoms_2=None) -> bool:
        sim = self.env.sim
        if sim.model is not self._model:  # a new model (a reset from XML, a hard reset): new ids
            self._index(sim.model)
        ids_1 = self._ids(geoms_1)
        ncon = int(sim.data.ncon)
        if ncon == 0:
            return False
        pairs = sim.data.contact.geom[:ncon]
        first_in_1, second_in_1 = np.isin(pairs[:, 0], ids_1), np.isin(pairs[:, 1], ids_1)
        if geoms_2 is None:
            return bool(np.any(first_in_1 | second_in_1))
        ids_2 = self._ids(geoms_2)
        first_in_2, second_in_2 = np.isin(pairs[:, 0], ids_2), np.isin(pairs[:, 1], ids_2)
        return bool(np.any((first_in_1 & second_in_2) | (first_in_2 & second_in_1)))

    def _index(self, model) -> None:
        self._model = model
        self._group_ids.clear()
        self._ids_of_name = {}
        for geom_id in range(model.ngeom):
            self._ids_of_name.setdefault(model.geom_id2name(geom_id), []).append(geom_id)

    def _ids(self, geoms) -> np.ndarray:
        if type(geoms) is str:  # robosuite's test: only an exact str is one name
            geoms = [geoms]
        elif isinstance(geoms, self._model_type):
            geoms = geoms.contact_geoms
        key = tuple(geoms)
        ids = self._group_ids.get(key)
        if ids is None:
            ids = np.array(sorted({i for name in set(key) for i in self._ids_of_name.get(name, [])}), dtype=np.int64)
            self._group_ids[key] = ids
        return ids


def install(env: Any) -> ContactCheck:
    """Replace ``env.check_contact`` (robosuite's method) on this instance by a :class:`ContactCheck`."""
    check = ContactCheck(env)
    env.check_contact = check
    return check
