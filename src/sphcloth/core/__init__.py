"""The shared SPH core below every physical package: parameters, wall primitives, cloth-surface geometry."""
