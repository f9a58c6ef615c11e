"""The simulator's MAVLink edge: transport -> codec -> session (STYLE "Layers that do not leak")."""
