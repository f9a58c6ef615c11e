"""Monte-Carlo formation simulation in one process (``gcs simulate`` runs ``python -m formation_mc``).

The ground station's cores (mission parsing, the virtual-structure
coordinator, phase logic and report computation of :mod:`gcs`) drive the
simulator's cores (:class:`vehicle_sim.sim.VehicleBatch`: dynamics,
controllers, Dryden wind) directly, without MAVLink or sockets, for many
seeds at once. This package is the only place besides the tests and the
orchestrator that uses both sides; ``gcs`` and ``vehicle_sim`` still never
import each other, and ``gcs simulate`` starts this package as a command.
"""
