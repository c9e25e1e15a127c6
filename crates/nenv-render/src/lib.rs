//! The path tracer of nenv (scene, BVH, integrator, film).
