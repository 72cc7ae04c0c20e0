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


@wp.kernel
def apply_emitter(
    step_index: wp.array(dtype=int),
    dt: float,
    host_time: float,
    host_previous_time: float,
    position: wp.vec3,
    direction: wp.vec3,
    speed: float,
    start: float,
    stop: float,
    interval: float,
    budget: int,
    capacity: int,
    disc_offsets: wp.array(dtype=wp.vec3),
    emitted: wp.array(dtype=int),
    active_count: wp.array(dtype=int),
    fluid_x: wp.array(dtype=wp.vec3),
    fluid_v: wp.array(dtype=wp.vec3),
    fluid_cloth_side: wp.array(dtype=int),
):
    """The discs due this step into the first inactive slots (``host_time`` -1: the step counter's time)."""
    k = wp.tid()
    step = step_index[0]
    t = emitter_time(step, dt, host_time)
    if not emitter_releases(t, emitter_previous_time(step, dt, host_time, host_previous_time), start, stop, interval):
        return
    if k >= budget - emitted[0]:
        return
    slot = active_count[0] + k
    if slot >= capacity:
        return
    elapsed = t - (start + float(emitter_layer(t, start, stop, interval)) * interval)
    fluid_x[slot] = position + disc_offsets[k] + direction * (speed * elapsed)
    fluid_v[slot] = direction * speed
    fluid_cloth_side[slot] = -1


@wp.kernel
def apply_emitter_count(
    step_index: wp.array(dtype=int),
    dt: float,
    host_time: float,
    host_previous_time: float,
    start: float,
    stop: float,
    interval: float,
    budget: int,
    capacity: int,
    disc_count: int,
    emitted: wp.array(dtype=int),
    active_count: wp.array(dtype=int),
):
    step = step_index[0]
    t = emitter_time(step, dt, host_time)
    if not emitter_releases(t, emitter_previous_time(step, dt, host_time, host_previous_time), start, stop, interval):
        return
    n = wp.min(disc_count, wp.min(budget - emitted[0], capacity - active_count[0]))
    if n > 0:
        emitted[0] = emitted[0] + n
        active_count[0] = active_count[0] + n


@wp.kernel
def apply_step_count(step_index: wp.array(dtype=int)):
    step_index[0] = step_index[0] + 1
