"""Loops composed by hand for the simulation tests (python-control blocks)."""

import math

import control as ct

import avsat

INF = math.inf


def composed_loop(kd=0.8, kv=1.0, tau=1.2, tau_a=0.5, kff=0.0, accel_limits=(-3, 2),
                  jerk_limits=(-INF, INF), velocity_limits=(-INF, INF)):
    """The issue's composed loop: the seed's controller, an actuator lag and a
    jerk limit, from python-control blocks (unbounded limits are identities)."""
    k1, k2, k3 = kd, kv, -kv - kd * tau
    return avsat.SaturatedLoop([
        ct.ss([], [], [], [[k1, k2, kff, -k1, k3]],
              inputs=["p_lead", "v_lead", "a_lead", "p", "v"], outputs=["a_cmd"],
              name="controller"),
        avsat.SaturationBlock(avsat.Saturation(*accel_limits), input="a_cmd",
                              output="a_sat", name="sat_a"),
        ct.ss([], [], [], [[1 / tau_a, -1 / tau_a]], inputs=["a_sat", "a"],
              outputs=["j_cmd"], name="lag_gain"),
        avsat.SaturationBlock(avsat.Saturation(*jerk_limits), input="j_cmd",
                              output="j", name="sat_j"),
        ct.tf([1], [1, 0], inputs="j", outputs="a", name="lag_int"),
        ct.tf([1], [1, 0], inputs="a", outputs="v_tilde", name="speed_int"),
        avsat.SaturationBlock(avsat.Saturation(*velocity_limits), input="v_tilde",
                              output="v", name="sat_v"),
        ct.tf([1], [1, 0], inputs="v", outputs="p", name="position_int"),
    ])


def two_delay_loop(sensor=0.25, speed=0.4, accel_limits=(-2, 2),
                   velocity_limits=(-5, 5)):
    """The seed's controller on a position measured `sensor` s late and a
    speed measured `speed` s late: two delay lines with different lags."""
    kd, kv, gap = 1.0, 2.0, 1.0
    return avsat.SaturatedLoop([
        ct.ss([], [], [], [[kd, kv, -kd, -kv - kd * gap]],
              inputs=["p_lead", "v_lead", "p_meas", "v_meas"], outputs=["a_cmd"],
              name="controller"),
        avsat.SaturationBlock(avsat.Saturation(*accel_limits), "a_cmd", "a",
                              name="sat_a"),
        ct.tf([1], [1, 0], inputs="a", outputs="v_tilde", name="speed"),
        avsat.SaturationBlock(avsat.Saturation(*velocity_limits), "v_tilde", "v",
                              name="sat_v"),
        ct.tf([1], [1, 0], inputs="v", outputs="p", name="position"),
        avsat.DelayBlock(sensor, "p", "p_meas", name="sensor_delay"),
        avsat.DelayBlock(speed, "v", "v_meas", name="speed_delay"),
    ])


def _seed_controller(p="p", v="v"):
    kd, kv, gap = 1.0, 2.0, 1.0
    return ct.ss([], [], [], [[kd, kv, -kd, -kv - kd * gap]],
                 inputs=["p_lead", "v_lead", p, v], outputs=["a_cmd"],
                 name="controller")


def _seed_plant(command, accel_limits, velocity_limits, gain):
    """Acceleration limit on ``gain * a`` (the scaled command), then 1/gain."""
    low, high = accel_limits
    return [
        avsat.SaturationBlock(avsat.Saturation(gain * low, gain * high), command,
                              "a_scaled_sat", name="sat_a"),
        ct.ss([], [], [], [[1 / gain]], inputs=["a_scaled_sat"], outputs=["a"],
              name="unscale"),
        ct.tf([1], [1, 0], inputs="a", outputs="v_tilde", name="speed"),
        avsat.SaturationBlock(avsat.Saturation(*velocity_limits), "v_tilde", "v",
                              name="sat_v"),
        ct.tf([1], [1, 0], inputs="v", outputs="p", name="position"),
    ]


def chained_delay_loop(first=0.1, second=0.15, gain=2.0, accel_limits=(-2, 2),
                       velocity_limits=(-8, 8)):
    """The seed's command delayed by `first`, scaled by a static `gain`, then
    delayed by `second`: two delays in series through a static block."""
    return avsat.SaturatedLoop([
        _seed_controller(),
        avsat.DelayBlock(first, "a_cmd", "a_cmd_first", name="first_delay"),
        ct.ss([], [], [], [[gain]], inputs=["a_cmd_first"], outputs=["a_scaled"],
              name="gain"),
        avsat.DelayBlock(second, "a_scaled", "a_late", name="second_delay"),
        *_seed_plant("a_late", accel_limits, velocity_limits, gain),
    ])


def summed_delay_loop(first=0.1, second=0.15, gain=2.0, accel_limits=(-2, 2),
                      velocity_limits=(-8, 8)):
    """`chained_delay_loop` with one delay of the summed length, the gain
    moved before it."""
    return avsat.SaturatedLoop([
        _seed_controller(),
        ct.ss([], [], [], [[gain]], inputs=["a_cmd"], outputs=["a_scaled"],
              name="gain"),
        avsat.DelayBlock(first + second, "a_scaled", "a_late", name="delay"),
        *_seed_plant("a_late", accel_limits, velocity_limits, gain),
    ])


def sensor_and_actuation_delay_loop(sensor=0.2, actuation=0.3, accel_limits=(-2, 2),
                                    velocity_limits=(-8, 8)):
    """A position measured `sensor` s late, the static controller on it, and
    its command acting `actuation` s late: p -> delay -> controller -> delay
    -> saturation."""
    return avsat.SaturatedLoop([
        avsat.DelayBlock(sensor, "p", "p_meas", name="sensor_delay"),
        _seed_controller(p="p_meas"),
        avsat.DelayBlock(actuation, "a_cmd", "a_cmd_late", name="actuation_delay"),
        *_seed_plant("a_cmd_late", accel_limits, velocity_limits, 1.0),
    ])
