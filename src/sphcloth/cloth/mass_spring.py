"""Mass-spring cloth with damped Verlet integration (Harada 2007, section 4, eq. 3-4).

    x(t+dt) = x(t) + d (x(t) - x(t-dt)) + F / m dt^2                                       (eq. 3)
    F_spring,i = sum_adj k_adj (|x_ij| - l_adj) x_ij / |x_ij|
                 + sum_diag k_diag (|x_ij| - l_diag) x_ij / |x_ij|                                  (eq. 4)

with F = m g + F_spring + F_fluid. The paper's damping factor is d = exp(-damping * dt), so ``damping`` [1/s] is a
rate independent of the step. Springs are gathered per vertex from a CSR list holding each spring twice, inside the
integration kernel (one pass over the vertices), which reads the old positions and writes only its own vertex's new
one, so it may be split over CPU threads.
"""

import warp as wp


@wp.struct
class ClothMassSpring:
    """The cloths' mass-spring model: each vertex's inverse mass [1/kg] and damping rate [1/s], and its springs
    ``vertex_spring_start[i]`` to ``[i + 1]`` (each spring listed at both ends) with the neighbour at the other end,
    rest length [m] and stiffness [N/m]."""

    inv_mass: wp.array(dtype=float)
    damping: wp.array(dtype=float)
    vertex_spring_start: wp.array(dtype=int)
    neighbor: wp.array(dtype=int)
    rest_length: wp.array(dtype=float)
    stiffness: wp.array(dtype=float)


@wp.func
def eval_cloth_spring_force(i: int, cloth_x: wp.array(dtype=wp.vec3), springs: ClothMassSpring):
    """Eq. 4: the force [N] of vertex i's adjacent and diagonal springs on it."""
    xi = cloth_x[i]
    f = wp.vec3(0.0)
    for s in range(springs.vertex_spring_start[i], springs.vertex_spring_start[i + 1]):
        xij = cloth_x[springs.neighbor[s]] - xi
        length = wp.length(xij)
        if length > 1.0e-12:
            f += (springs.stiffness[s] * (length - springs.rest_length[s]) / length) * xij
    return f


@wp.func
def clamp_to_box(x: wp.vec3, lower: wp.vec3, upper: wp.vec3):
    """x held in the box [lower, upper] [m], axis by axis."""
    return wp.vec3(
        wp.clamp(x[0], lower[0], upper[0]),
        wp.clamp(x[1], lower[1], upper[1]),
        wp.clamp(x[2], lower[2], upper[2]),
    )


@wp.kernel
def integrate_cloth(
    index_offset: int,
    cloth_x: wp.array(dtype=wp.vec3),
    cloth_v: wp.array(dtype=wp.vec3),
    cloth_fluid_force: wp.array(dtype=wp.vec3),
    cloth_extra_force: wp.array(dtype=wp.vec3),
    springs: ClothMassSpring,
    gravity: wp.vec3,
    domain_lower: wp.vec3,
    domain_upper: wp.vec3,
    dt: float,
    cloth_x_out: wp.array(dtype=wp.vec3),
    cloth_v_out: wp.array(dtype=wp.vec3),
):
    """Eq. 3 with F = m g + springs (eq. 4, gathered here) + the fluid's reaction (``cloth_fluid_force``, eq. 10)
    + ``cloth_extra_force`` (bending, zero without it) [N]."""
    i = wp.tid() + index_offset
    x = cloth_x[i]
    w = springs.inv_mass[i]
    if w == 0.0:
        cloth_x_out[i] = x
        cloth_v_out[i] = wp.vec3(0.0)
        return
    f = (cloth_fluid_force[i] + cloth_extra_force[i]) + eval_cloth_spring_force(i, cloth_x, springs)
    d = wp.exp(-springs.damping[i] * dt)
    a = gravity + f * w
    # eq. 3 with v = (x(t) - x(t-dt)) / dt kept instead of x(t-dt): the same update, but float32 positions 1.5 m
    # from the origin cannot hold a step's g dt^2 = 0.4 um (their spacing is 0.12 um)
    v_new = d * cloth_v[i] + a * dt
    x_new = x + v_new * dt
    # the box walls hold the cloth too; the paper has no cloth-wall contact, this only keeps it in the domain
    x_box = clamp_to_box(x_new, domain_lower, domain_upper)
    cloth_x_out[i] = x_box
    cloth_v_out[i] = v_new + (x_box - x_new) / dt  # a wall stops the motion into it
