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
