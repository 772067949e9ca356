"""The engine core: scenes, materials, walls, build-time features, devices, the OpenCL engine and
its float64 NumPy reference. SI units. Imports nothing from the layers above it."""
