"""The shared core below every physical package: parameters, wall primitives and cloth-surface geometry."""
