"""Perception as pure functions on arrays: camera extrinsics from an ArUco marker, depth
averaging, clouds in `base`, table removal, the container cloud C_k, and object identification.

Sim and real cameras feed the same functions (robot/perception.py runs them on a station)."""
