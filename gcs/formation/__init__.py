"""The formation core: the virtual-structure law of SPEC §5 and what judges it (pure).

The ground station (``gcs run``, ``gcs fly``) and ``gcs simulate`` (:mod:`formation_mc`) both fly
with this package; its modules are imported one by one (this file imports none, so the mission
parser can load :mod:`gcs.formation.params` without numba).
"""
