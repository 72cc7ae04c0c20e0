"""The shared SPH core below every physical package: parameters, wall primitives, cloth-surface geometry, and the
building of the structs kernels take."""
