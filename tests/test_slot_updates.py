"""Per-slot updates of the feed-forward controller's filter (issue 14 item 1,
``visual.feedforward.updates: slot``): the time-multiplexed camera evaluates each diode
slot as soon as it ends, against the previous cycle's pause, and the filter takes that
diode then, instead of all four when the cycle ends."""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from optiguide.camera.cycle_processing import process_cycle
from optiguide.camera.light_model import sample
from optiguide.camera.multiplexing import Multiplexing
from optiguide.estimation import ObjectMotionFilterConfig, diode_point_covariances
from optiguide.experiments.camera_stationary import reference_camera
from optiguide.kinematics import AMTEC_R7
from optiguide.reference import Q_REF
from optiguide.systems.object_motion import ObjectMotionEstimator
from optiguide.systems.stereo_camera import StereoCameraSystem, still_pose_samples

SEED = 3
RECORD = Multiplexing().record_samples


def _slot_means(X_OE, config, cycle, slot):
    """A slot's settled means (2, 3) and mean time, sample by sample with the camera's
    own draws (keyed by (seed, cycle)), not through the batch kernel."""
    draws = np.random.default_rng([SEED, cycle]).standard_normal((100, 2, 3))
    values, times = [], []
    for within in range(4, 20):
        m = 20 * slot + within
        index = 100 * cycle + m
        values.append(sample(index * 0.001, index, X_OE, config, draws[m]))
        times.append(index * 0.001)
    return np.mean(values, axis=0), np.mean(times)


def _still_camera(slot_results):
    config, X_BE, X_BO = reference_camera()
    X_OE = np.linalg.inv(X_BO) @ X_BE
    camera = StereoCameraSystem(config, SEED, record_length=RECORD, slot_results=slot_results)
    simulator = Simulator(camera)
    context = simulator.get_mutable_context()
    camera.GetInputPort("object_to_end_effector_samples").FixValue(context,
                                                                   still_pose_samples(X_OE, config, RECORD))
    return camera, simulator, context, config, X_OE


def test_a_slot_is_its_own_samples_compensated_against_the_previous_cycles_pause():
    camera, simulator, context, config, X_OE = _still_camera(slot_results=True)
    timing = camera.GetUniquePeriodicDiscreteUpdateAttribute()
    assert (timing.period_sec(), timing.offset_sec()) == (0.02, 0.0005), "every slot, 0.5 ms after its end"
    seen = []
    for s in range(15):  # cycles 0, 1, 2
        simulator.AdvanceTo((s + 1) * 0.02 + 0.0008)
        point = camera.GetOutputPort("slot_point").Eval(context).copy()
        index = camera.GetOutputPort("slot_index").Eval(context)[0]
        time = camera.GetOutputPort("slot_time").Eval(context)[0]
        assert index == s
        cycle, slot = divmod(s, 5)
        means, mean_time = _slot_means(X_OE, config, cycle, slot)
        assert time == pytest.approx(mean_time, abs=1e-12)
        if slot == 4 or cycle == 0:
            assert np.all(np.isnan(point)), "the pause slot has no diode; before the first pause, no background"
            continue
        # The established cycle processing, given this slot and the previous cycle's pause.
        slot_means = np.full((2, 5, 3), np.nan)
        slot_means[:, slot] = means
        slot_means[:, 4] = _slot_means(X_OE, config, cycle - 1, 4)[0]
        for other in set(range(4)) - {slot}:
            slot_means[:, other] = means  # placeholders: only the slot's own row is compared
        expected = process_cycle(slot_means, config).p_OL[slot]
        np.testing.assert_allclose(point, expected, rtol=0, atol=1e-12)
        seen.append(point)
    assert len(seen) == 8
    # And the cycle's own pose (its pause, its diodes) is evaluated as without slots.
    assert list(camera.GetOutputPort("cycle_counts").Eval(context)) == [3.0, 0.0]


def test_slot_results_leave_the_cycles_outputs_bit_for_bit():
    outputs = {}
    for slot_results in (False, True):
        camera, simulator, context, _, _ = _still_camera(slot_results)
        simulator.AdvanceTo(0.4008)
        outputs[slot_results] = {name: np.array(camera.GetOutputPort(name).Eval(context), copy=True)
                                 for name in ("pose_valid", "slot_times", "diode_signals", "diode_points",
                                              "cycle_index", "cycle_counts")}
        outputs[slot_results]["pose"] = camera.GetOutputPort("object_to_end_effector").Eval(
            context).GetAsMatrix4()
    for name, value in outputs[False].items():
        np.testing.assert_array_equal(outputs[True][name], value, err_msg=name)


def test_slot_results_are_refused_for_the_colour_camera():
    config, _, _ = reference_camera()
    colour = dataclasses.replace(config, multiplexing=Multiplexing(mode="colour"))
    with pytest.raises(ValueError, match="colour camera has no diode slots"):
        StereoCameraSystem(colour, slot_results=True)
    with pytest.raises(ValueError, match="updates='slot' is for the time-multiplexed camera"):
        ObjectMotionEstimator(AMTEC_R7, colour, ObjectMotionFilterConfig(), np.eye(4), np.tile(np.eye(3), (4, 1, 1)),
                              offset=0.00075, updates="slot")


def test_each_diode_reaches_the_filter_when_its_slot_ends():
    """Camera and estimator at rest: from the second cycle on, the estimate's time is
    the newest diode slot's mean time 0.75 ms after that slot ends (not the cycle's
    last slot's at its end); every diode is taken once, the pause counts the cycle; the
    estimate converges on the true X_BO."""
    from optiguide.experiments.camera_stationary import estimator_at_rest

    config, X_BE, X_BO = reference_camera()
    X_OE = np.linalg.inv(X_BO) @ X_BE
    X_BO_off = X_BO.copy()
    X_BO_off[:3, 3] += [0.002, -0.002, 0.001]
    rest = estimator_at_rest(config, X_BE, X_BO, seed=SEED, X_BO_initial=X_BO_off, updates="slot", start_time=0.2)
    estimator, simulator, motion = rest.estimator, rest.simulator, rest.object_motion
    assert rest.camera.HasOutputPort("slot_point")
    timing = estimator.GetUniquePeriodicDiscreteUpdateAttribute()
    assert (timing.period_sec(), timing.offset_sec()) == (0.02, 0.00075)
    estimator_context = estimator.GetMyContextFromRoot(simulator.get_context())
    simulator.AdvanceTo(0.2 + 0.00085)
    assert motion()[0] == pytest.approx(0.2), "held at the initial estimate until start_time"
    np.testing.assert_allclose(motion()[1:4], X_BO_off[:3, 3], atol=1e-15)
    for slot in range(4):  # the cycle (0.2, 0.3] s
        simulator.AdvanceTo(0.2 + 0.02 * (slot + 1) + 0.00085)
        assert motion()[0] == pytest.approx(0.2 + 0.02 * slot + (0.004 + 0.019) / 2, abs=1e-12), slot
    simulator.AdvanceTo(1.0 + 0.00085)
    with_update, without = estimator.GetOutputPort("cycle_counts").Eval(estimator_context)[:2]
    accepted, gated, not_seen = estimator.GetOutputPort("diode_counts").Eval(estimator_context)
    assert (with_update, without) == (8, 0), "cycles 2..9 counted at their pauses"
    assert (accepted, gated, not_seen) == (32, 0, 0), "one diode per slot, four per cycle"
    # At the diodes' centroid, from 2 mm / 3.5 mm off: within the camera's static
    # reflection bias (~0.25 mm in z, the same with cycle updates: -0.50 there against
    # -0.47 mm here at 1 s for this seed) and the noise of 32 diodes.
    centroid_O = (config.p_EL @ X_OE[:3, :3].T + X_OE[:3, 3]).mean(axis=0)
    R, p = motion()[4:13].reshape(3, 3), motion()[1:4]
    np.testing.assert_allclose(R @ centroid_O + p, X_BO[:3, :3] @ centroid_O + X_BO[:3, 3], atol=0.6e-3)


def test_the_feedforward_controller_takes_each_diode_when_its_slot_ends_by_default():
    """The scenario's default (``visual.feedforward.updates: slot``) wires the camera's
    slot outputs to a filter that runs every slot; ``cycle`` wires the cycle's; the
    colour camera, without slots, runs its per-sample updates either way; the seed's
    controller has no filter and its camera no slot outputs."""
    from optiguide.control_diagram import build_control_diagram
    from optiguide.resources import resolve_scenario
    from optiguide.scenario import load_scenario

    def periods(overrides):
        control = build_control_diagram(load_scenario(resolve_scenario("fast_short"), overrides), logging=False)
        camera = control.diagram.GetSubsystemByName("stereo_camera")
        has_slots = camera.HasOutputPort("slot_point")
        estimator = control.systems.get("object_motion_estimator")
        if estimator is None:
            return has_slots, None
        return has_slots, estimator.GetUniquePeriodicDiscreteUpdateAttribute().period_sec()

    assert load_scenario(resolve_scenario("fast_short")).visual.feedforward.updates == "slot"
    assert periods([]) == (True, 0.02)
    assert periods(["visual.feedforward.updates=cycle"]) == (False, 0.1)
    assert periods(["visual.feedforward.noise_adaptation=imm"]) == (True, 0.02)
    assert periods(["camera.multiplexing=colour"]) == (False, 0.001)
    assert periods(["visual.controller=seed"]) == (False, None)


def test_an_unknown_update_timing_is_refused_with_the_key():
    from optiguide.resources import resolve_scenario
    from optiguide.scenario import ScenarioError, load_scenario

    with pytest.raises(ScenarioError, match="visual.feedforward.updates' must be one of"):
        load_scenario(resolve_scenario("fast_short"), ["visual.feedforward.updates=diode"])


def test_on_fast_short_per_slot_updates_lag_less_at_constant_speed_than_per_cycle():
    """What the per-slot updates are for: the diode of slot i reaches the filter 20 (4 - i)
    ms sooner, so the estimate, and the target predicted from it, lag the object less.
    Measured (default noise, camera seed 0, no twin): constant-speed max 53.4 mm with
    cycle updates, 28.4 mm with slot updates (seeds 1, 2: 56.4 / 54.5 -> 31.2 / 27.9)."""
    from optiguide.experiments.closed_loop import run_closed_loop_with_signals
    from optiguide.resources import resolve_scenario
    from optiguide.scenario import load_scenario

    maxima = {}
    for updates in ("cycle", "slot"):
        scenario = load_scenario(resolve_scenario("fast_short"), [f"visual.feedforward.updates={updates}"])
        summary, _ = run_closed_loop_with_signals(scenario, progress=False, twin=False)
        assert summary["stable"] is True, summary["stability"]["reason"]
        maxima[updates] = summary["tracking_error"]["constant_speed"]["max_position_mm"]
    assert maxima["slot"] < 0.7 * maxima["cycle"], maxima


def _moving_X_OE(X_OE, m, speed=0.05):
    """The EE at A/D sample m, translating along O's x at ``speed`` [m/s]."""
    X = X_OE.copy()
    X[0, 3] += speed * m * 0.001
    return X


def test_a_slot_of_a_moving_arm_is_read_from_its_own_samples():
    """The record moves with time (the EE at 50 mm/s): each slot's diode is triangulated
    from the poses of that slot's own samples, compensated against the pause of the
    cycle before, taken at its own samples; a record read one sample off is 0.05 mm
    off here (found in review: a still record cannot tell)."""
    camera, simulator, context, config, X_OE = _still_camera(slot_results=True)
    port = camera.GetInputPort("object_to_end_effector_samples")
    from optiguide.systems.stereo_camera import pose_samples_vector

    def means(cycle, slot):
        draws = np.random.default_rng([SEED, cycle]).standard_normal((100, 2, 3))
        values = [sample(index * 0.001, index, _moving_X_OE(X_OE, index), config, draws[index - 100 * cycle])
                  for index in range(100 * cycle + 20 * slot + 4, 100 * cycle + 20 * slot + 20)]
        return np.mean(values, axis=0)

    compared = 0
    for s in range(15):
        newest = 20 * (s + 1)
        port.FixValue(context, pose_samples_vector(np.array(
            [_moving_X_OE(X_OE, m) for m in range(newest - RECORD + 1, newest + 1)])))
        simulator.AdvanceTo((s + 1) * 0.02 + 0.0008)
        cycle, slot = divmod(s, 5)
        if slot == 4 or cycle == 0:
            continue
        slot_means = np.repeat(means(cycle, slot)[:, None], 5, axis=1)
        slot_means[:, 4] = means(cycle - 1, 4)
        expected = process_cycle(slot_means, config).p_OL[slot]
        np.testing.assert_allclose(camera.GetOutputPort("slot_point").Eval(context), expected, rtol=0, atol=1e-12)
        compared += 1
    assert compared == 8


def _standalone_estimator(monkeypatch=None, imm=None):
    """The per-slot estimator alone, its inputs set by hand before each slot's update."""
    config, X_BE, X_BO = reference_camera()
    X_OE = np.linalg.inv(X_BO) @ X_BE
    covariances = diode_point_covariances(config, X_OE)
    estimator = ObjectMotionEstimator(AMTEC_R7, config, ObjectMotionFilterConfig(), X_BO, covariances,
                                      offset=0.00075, updates="slot", imm=imm)
    simulator = Simulator(estimator)
    context = simulator.get_mutable_context()
    true_points = config.p_EL @ X_OE[:3, :3].T + X_OE[:3, 3]

    def feed(s, point, joints=None, index=None):
        """Slot s's diode ``point`` (3, NaN: not seen), then the update after it; the
        camera's slot index ``index`` (default s)."""
        estimator.GetInputPort("slot_point").FixValue(context, np.asarray(point, dtype=float))
        estimator.GetInputPort("slot_time").FixValue(context, [0.02 * s + 0.0115])
        estimator.GetInputPort("slot_index").FixValue(context, [float(s if index is None else index)])
        estimator.GetInputPort("position_measured_record").FixValue(
            context, np.tile(Q_REF, RECORD) if joints is None else joints)
        simulator.AdvanceTo(0.02 * (s + 1) + 0.00085)

    return estimator, context, feed, config, covariances, true_points, X_BO


def test_the_estimator_places_each_slots_diode_with_that_slots_settled_joints(monkeypatch):
    """Joints that encode their sample index: the slot's diode is placed in B with FK of
    exactly that slot's settled samples and its own p_EL, updated with its own
    covariance, re-acquiring after a cycle's worth (four) of rejected frames."""
    import optiguide.systems.object_motion as module

    placed, updates = [], []
    original_place, original_update = module.diode_position_in_base, module.update_cycle
    monkeypatch.setattr(module, "diode_position_in_base",
                        lambda Q, p_EL_i, params: placed.append((Q.copy(), p_EL_i.copy()))
                        or original_place(Q, p_EL_i, params))

    def update(*args, **kwargs):
        updates.append((args[4].copy(), kwargs.get("reacquire_after")))
        return original_update(*args, **kwargs)

    monkeypatch.setattr(module, "update_cycle", update)
    estimator, context, feed, config, covariances, true_points, _ = _standalone_estimator()
    feed(4, [np.nan] * 3)  # the first pause
    s = 7  # cycle 1, slot 2: samples 140 .. 159, the record's newest 160
    newest = 20 * (s + 1)
    indices = np.arange(newest - RECORD + 1, newest + 1)
    joints = (Q_REF[None, :] + 1e-5 * indices[:, None]).ravel()
    feed(s, true_points[2], joints)
    (Q, p_EL_i), = placed
    np.testing.assert_array_equal(Q, Q_REF[None, :] + 1e-5 * np.arange(144, 160)[:, None])
    np.testing.assert_array_equal(p_EL_i, config.p_EL[2])
    (covariance, reacquire_after), = updates
    np.testing.assert_array_equal(covariance, covariances[2:3])
    assert reacquire_after == 4


def test_a_stale_slot_is_not_taken_and_each_cycle_is_counted_at_its_pause():
    estimator, context, feed, config, _, true_points, _ = _standalone_estimator()
    state = lambda: estimator.GetOutputPort("object_motion").Eval(context).copy()  # noqa: E731
    counts = lambda: tuple(estimator.GetOutputPort("cycle_counts").Eval(context)[:2])  # noqa: E731
    for s in range(5):
        feed(s, true_points[s] if s < 4 else [np.nan] * 3)
    assert counts() == (0, 0), "the first cycle has no pause to compensate against: not counted"
    assert tuple(estimator.GetOutputPort("diode_counts").Eval(context)) == (0, 0, 0)
    for s in range(5, 10):  # cycle 1: every diode seen
        feed(s, true_points[s - 5] if s < 9 else [np.nan] * 3)
    assert counts() == (1, 0)
    for s in range(10, 15):  # cycle 2: none seen
        feed(s, [np.nan] * 3)
    assert counts() == (1, 1), "the accepted diodes of cycle 1 do not carry over"
    assert estimator.GetOutputPort("last_cycle").Eval(context)[6] == 0.0
    feed(15, true_points[0])
    # At slot 17's end the camera's index still names slot 16, a diode slot (a stale
    # value): not taken (found in review: a stale pause index could not tell).
    feed(16, true_points[1])
    before, counts_before = state(), counts()
    feed(17, true_points[2], index=16)
    np.testing.assert_array_equal(state(), before)
    assert counts() == counts_before
    feed(18, true_points[3])
    assert state()[0] == pytest.approx(0.02 * 18 + 0.0115), "the next slot is"


def test_with_a_diode_out_of_view_the_filter_still_reacquires_after_a_step():
    """Diode 4 hidden; the object steps 30 mm along B's x (the diodes seen 30 mm off in
    O): the three seen diodes are gated out until four in a row have been, then the
    filter re-acquires (found in review: a frame without a seen diode broke the run, and
    a 30 mm step took 0.33 s and 19 gated diodes)."""
    estimator, context, feed, config, _, true_points, X_BO = _standalone_estimator()
    rng = np.random.default_rng(4)
    shifted = true_points - (X_BO[:3, :3].T @ [0.03, 0.0, 0.0])  # the object 30 mm further along B's x
    for s in range(40):
        cycle, slot = divmod(s, 5)
        if slot == 4 or slot == 3:
            feed(s, [np.nan] * 3)
            continue
        points = true_points if cycle < 5 else shifted
        feed(s, points[slot] + rng.normal(scale=0.1e-3, size=3))
    accepted, gated, not_seen = estimator.GetOutputPort("diode_counts").Eval(context)
    # Cycle 5's three seen diodes rejected, the hidden one skipped, cycle 6's first
    # rejected as the fourth: reset, and that diode re-applied (accepted) from the reset.
    assert gated == 3, "re-acquired after four diodes rejected in a row, across the hidden one"
    position = estimator.GetOutputPort("object_motion").Eval(context)[1:4]
    np.testing.assert_allclose(position, X_BO[:3, 3] + [0.03, 0.0, 0.0], atol=1e-3)


def test_with_the_imm_each_slot_is_a_quarter_cycles_frame(monkeypatch):
    """The two-model estimator per slot: imm_cycle gets the slot's one diode as a frame
    of four per cycle (its switch matrix the cycle's fourth root), and the output is the
    models' mixture at that diode's time."""
    import optiguide.systems.object_motion as module
    from optiguide.estimation_imm import ImmConfig

    frames = []
    original = module.imm_cycle

    def imm_cycle(*args, **kwargs):
        frames.append((len(args[2]), kwargs.get("frames_per_cycle")))
        return original(*args, **kwargs)

    monkeypatch.setattr(module, "imm_cycle", imm_cycle)
    estimator, context, feed, config, _, true_points, _ = _standalone_estimator(imm=ImmConfig())
    for s in range(10):
        feed(s, true_points[s % 5] if s % 5 < 4 else [np.nan] * 3)
    assert frames == [(1, 4)] * 4, "cycle 1's four diodes, one per call, after the first pause"
    assert estimator.GetOutputPort("object_motion").Eval(context)[0] == pytest.approx(0.02 * 8 + 0.0115)


def test_a_run_started_on_a_cycle_boundary_counts_no_cycle_without_a_background():
    """Started at t0 = 0.1 s (the camera takes no sample of cycle 0's pause): the cycle
    after it has no background either and counts for nothing, as the run's first cycle
    does (found in review: the pause slot's end alone had set the flag)."""
    from optiguide.experiments.camera_stationary import estimator_at_rest

    config, X_BE, X_BO = reference_camera()
    for t0, expected in ((0.05, (4, 0)), (0.1, (3, 0)), (0.1003, (3, 0))):
        rest = estimator_at_rest(config, X_BE, X_BO, seed=SEED, updates="slot")
        rest.simulator.get_mutable_context().SetTime(t0)
        rest.simulator.Initialize()
        rest.simulator.AdvanceTo(t0 + 0.5)
        context = rest.estimator.GetMyContextFromRoot(rest.simulator.get_context())
        counts = tuple(rest.estimator.GetOutputPort("cycle_counts").Eval(context)[:2])
        assert counts == expected, (t0, counts)
        assert rest.estimator.GetOutputPort("diode_counts").Eval(context)[2] == 0, t0
