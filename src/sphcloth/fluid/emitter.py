"""Emitters: nozzles that inject discs of fluid particles into preallocated inactive slots.

A disc of particles at the rest spacing s leaves the nozzle every ``s / speed`` seconds, so the stream has the rest
spacing along its axis too. Each new disc is advanced by the time elapsed since its nominal release, which keeps the
spacing exact whatever the step. Slots are taken from the front of the inactive tail (rows ``active_count ...``),
whose creation indices are the lowest unused ones, so creation order is activation order. Emission is decided on the
device from the step counter: no host decision per step, and a frame of steps stays capturable as a CUDA graph.
"""

import warp as wp


@wp.func
def emitter_layer(t: float, start: float, stop: float, interval: float):
    """Index of the last disc released by time t [s], or -1."""
    if t < start or t >= stop:
        return -1
    return int(wp.floor((t - start) / interval))


@wp.func
def emitter_releases(time: float, previous_time: float, start: float, stop: float, interval: float):
    """A disc is due at ``time`` [s] when its index changed since ``previous_time`` (negative: the first step)."""
    layer = emitter_layer(time, start, stop, interval)
    previous = -1
    if previous_time >= 0.0:
        previous = emitter_layer(previous_time, start, stop, interval)
    return layer >= 0 and layer != previous


@wp.func
def emitter_time(step: int, dt: float, host_time: float):
    """This step's time [s]: the host's (a varying step, ``fluid.dfsph``), or step x dt where it gives -1 (a fixed
    step, decided on the device: a frame of steps stays capturable)."""
    if host_time >= 0.0:
        return host_time
    return float(step) * dt


@wp.func
def emitter_previous_time(step: int, dt: float, host_time: float, host_previous_time: float):
    if host_time >= 0.0:
        return host_previous_time
    if step > 0:
        # the last step's time to the bit, so that every disc's release lies in exactly one step's (previous, t]:
        # t - dt rounds apart from it in float32, and a disc whose release it puts back in the layer before leaves
        # twice, on top of itself
        return float(step - 1) * dt
    return -1.0


@wp.struct
class EmitterClock:
    """The step's time as the emitters read it: the step counter (the emitter phase advances it), the model's time
    step [s], and the host's time at this step's start and the last's [s] where an adaptive solver varies the step
    (-1: both from the counter)."""

    step_index: wp.array(dtype=int)
    dt: float
    host_time: float
    host_previous_time: float


@wp.struct
class Nozzle:
    """One emitter as its kernels read it: its position [m], unit direction and speed [m/s], the window its discs
    leave in, ``start`` to ``stop`` [s], one every ``interval`` [s], its disc of offsets [m], the most particles it may
    emit (``budget``) and how many it has (``emitted``), and the fluid's particle capacity."""

    position: wp.vec3
    direction: wp.vec3
    speed: float
    start: float
    stop: float
    interval: float
    disc_offsets: wp.array(dtype=wp.vec3)
    budget: int
    emitted: wp.array(dtype=int)
    particle_capacity: int


@wp.func
def disc_due(clock: EmitterClock, nozzle: Nozzle):
    """Whether the nozzle releases a disc this step, and the step's time [s]."""
    step = clock.step_index[0]
    t = emitter_time(step, clock.dt, clock.host_time)
    previous = emitter_previous_time(step, clock.dt, clock.host_time, clock.host_previous_time)
    return emitter_releases(t, previous, nozzle.start, nozzle.stop, nozzle.interval), t


@wp.kernel
def apply_emitter(
    clock: EmitterClock,
    nozzle: Nozzle,
    active_count: wp.array(dtype=int),
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_cloth_side: wp.array(dtype=int),
):
    """The discs due this step into the first inactive slots (``host_time`` -1: the step counter's time)."""
    k = wp.tid()
    due, t = disc_due(clock, nozzle)
    if not due:
        return
    if k >= nozzle.budget - nozzle.emitted[0]:
        return
    slot = active_count[0] + k
    if slot >= nozzle.particle_capacity:
        return
    start, interval = nozzle.start, nozzle.interval
    elapsed = t - (start + float(emitter_layer(t, start, nozzle.stop, interval)) * interval)
    fluid_x[slot] = nozzle.position + nozzle.disc_offsets[k] + nozzle.direction * (nozzle.speed * elapsed)
    fluid_v[slot] = nozzle.direction * nozzle.speed
    fluid_cloth_side[slot] = -1


@wp.kernel
def apply_emitter_count(clock: EmitterClock, nozzle: Nozzle, active_count: wp.array(dtype=int)):
    """The discs due this step counted in the nozzle's ``emitted`` and in the active count."""
    due, t = disc_due(clock, nozzle)
    if not due:
        return
    emitted = nozzle.emitted
    disc_count = nozzle.disc_offsets.shape[0]
    n = wp.min(disc_count, wp.min(nozzle.budget - emitted[0], nozzle.particle_capacity - active_count[0]))
    if n > 0:
        emitted[0] = emitted[0] + n
        active_count[0] = active_count[0] + n


@wp.kernel
def apply_step_count(step_index: wp.array(dtype=int)):
    step_index[0] = step_index[0] + 1
