"""The hopper experiment on top of the engine: the scene-file schema, the hopper geometry and its
fill, the protocol (fill, open, flow, first clog), clog criteria, arches, presets, estimates,
snapshots. Imports only the engine core and the base modules (errors, datafiles, progress)."""
