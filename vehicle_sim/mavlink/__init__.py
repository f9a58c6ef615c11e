"""The simulator's MAVLink edge: transport -> codec -> session (CONTRIBUTING.md "Layers that do not leak")."""
