"""The shared SPH core below every physical package: fluid parameters, wall primitives, surface geometry."""
