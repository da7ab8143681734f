"""The stereo camera LeafSystem and its light model (SPEC §5)."""

from pathlib import Path

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from optiguide.camera.cycle_processing import process_cycle
from optiguide.camera.light_model import sample
from optiguide.camera.multiplexing import Multiplexing
from optiguide.camera.parameters import Disturbances, StereoCameraParameters
from optiguide.camera.psd import PsdConfig, background_compensation
from optiguide.experiments.camera_stationary import reference_camera, run_stationary
from optiguide.kinematics import rotation_vector
from optiguide.systems.stereo_camera import StereoCameraSystem, still_pose_samples

IDEAL = Disturbances.none()


def _camera_context(config, X_BE, X_BO, seed=0):
    camera = StereoCameraSystem(config, seed)
    simulator = Simulator(camera)
    context = simulator.get_mutable_context()
    camera.GetInputPort("object_to_end_effector_samples").FixValue(
        context, still_pose_samples(np.linalg.inv(X_BO) @ X_BE, config))
    return camera, simulator, context


@pytest.mark.parametrize("estimator", ["linear", "svd"])
def test_noise_off_pose_equals_the_truth(estimator):
    config, X_BE, X_BO = reference_camera(IDEAL, psd=PsdConfig(adc_bits=0), estimator=estimator)
    camera, simulator, context = _camera_context(config, X_BE, X_BO)
    simulator.AdvanceTo(0.1008)  # the cycle is evaluated 0.5 ms after its end
    X_OE = camera.GetOutputPort("object_to_end_effector").Eval(context).GetAsMatrix4()
    X_OE_true = np.linalg.inv(X_BO) @ X_BE
    np.testing.assert_allclose(X_OE[:3, 3], X_OE_true[:3, 3], atol=1e-9)
    assert np.linalg.norm(rotation_vector(X_OE[:3, :3] @ X_OE_true[:3, :3].T)) < 1e-9
    assert camera.GetOutputPort("pose_valid").Eval(context)[0] == 1.0


def test_outputs_change_only_at_cycle_ends_and_slots_are_time_stamped():
    config, X_BE, X_BO = reference_camera()
    camera, simulator, context = _camera_context(config, X_BE, X_BO)
    timing = camera.GetUniquePeriodicDiscreteUpdateAttribute()
    assert (timing.period_sec(), timing.offset_sec()) == (0.1, 0.0005), "once per camera cycle, 0.5 ms after its end"
    assert config.multiplexing.samples_per_cycle == 100, "the A/D samples every 1 ms"
    history = []
    for k in range(1, 301):
        simulator.AdvanceTo(k * 0.001 + 0.0008)
        history.append(camera.GetOutputPort("object_to_end_effector").Eval(context).translation().copy())
    history = np.array(history)
    changes = np.flatnonzero(np.any(np.diff(history, axis=0) != 0.0, axis=1)) + 1
    np.testing.assert_array_equal(changes + 1, [100, 200, 300], err_msg="new pose only every 100 ms")
    slot_times = camera.GetOutputPort("slot_times").Eval(context)
    # The third cycle (0.2, 0.3] s: each slot's settled samples, 4 ms after its start.
    np.testing.assert_allclose(slot_times, 0.2 + np.arange(5) * 0.02 + (0.004 + 0.019) / 2, atol=1e-12)
    assert list(camera.GetOutputPort("cycle_counts").Eval(context)) == [3.0, 0.0]


def _cycle_means(configuration, X_OE, cycle=0):
    """One cycle's slot means (2, 5, 3) of the EE still at X_OE, the settled samples."""
    sums, counts = np.zeros((2, 5, 3)), np.zeros(5)
    for m in range(100):
        index = cycle * 100 + m
        slot, within = divmod(m, 20)
        if within * 0.001 >= 0.004 - 1e-12:
            sums[:, slot] += sample(index * 0.001, index, X_OE, configuration, np.zeros((2, 3)))
            counts[slot] += 1
    return sums / counts[None, :, None]


def test_constant_background_is_removed_exactly_and_drift_is_reported():
    # Only background light (constant), no noise, no quantisation: eq. 6.15 is exact.
    with_background = Disturbances(noise_xy=0, noise_sum=0, reflection_power=0, afterglow_power=0,
                                   background_power=0.2)
    config, X_BE, X_BO = reference_camera(with_background, psd=PsdConfig(adc_bits=0))
    ideal_config, _, _ = reference_camera(IDEAL, psd=PsdConfig(adc_bits=0))
    X_OE = np.linalg.inv(X_BO) @ X_BE

    def cycle_means(configuration, cycle=0):
        return _cycle_means(configuration, X_OE, cycle)

    raw = cycle_means(config)
    assert not np.allclose(raw[:, :4, :2], cycle_means(ideal_config)[:, :4, :2], atol=1e-6), (
        "the background must move the raw centroids (else this test shows nothing)"
    )
    corrected = process_cycle(raw, config).corrected
    np.testing.assert_allclose(corrected, process_cycle(cycle_means(ideal_config), ideal_config).corrected,
                               atol=1e-12, err_msg="eq. 6.15 removes a constant background exactly")
    # A drifting background is not removed: the error is there and reported, not hidden.
    drifting = Disturbances(noise_xy=0, noise_sum=0, reflection_power=0, afterglow_power=0,
                            background_power=0.2, background_power_drift=2.0)
    drift_config, _, _ = reference_camera(drifting, psd=PsdConfig(adc_bits=0))
    result = process_cycle(cycle_means(drift_config, cycle=5), drift_config)
    assert result.valid
    error = np.abs(result.X_OE[:3, 3] - X_OE[:3, 3]).max()
    assert error > 1e-5, f"a drifting background leaves an error ({error:.2e} m)"


def test_background_compensation_flags_a_diode_that_is_not_seen():
    x, y, ok = background_compensation(0.001, 0.002, 0.3, 0.0, 0.0, 0.2, minimum_signal=0.5)
    assert not ok and np.isnan(x) and np.isnan(y)


def test_a_saturated_sum_signal_is_not_used():
    """A slot whose sum signal reaches the saturation (the chain clips at 10 V) gives no
    chip point: eq. 6.15 on a clipped S is biased (found in review: the loop's cycles
    took clipped slots, 0.014-0.045 mm off, where the calibration refused them). At
    9.9 V the slot is used."""
    from optiguide.camera.psd import SATURATION_VOLTS

    x, y, ok = background_compensation(0.001, 0.002, 10.0, 0.0, 0.0, 0.2, minimum_signal=0.5)
    assert not ok and np.isnan(x) and np.isnan(y)
    assert background_compensation(0.001, 0.002, SATURATION_VOLTS - 0.05, 0.0, 0.0, 0.2, minimum_signal=0.5)[2]
    config, X_BE, X_BO = reference_camera()
    means = _cycle_means(config, np.linalg.inv(X_BO) @ X_BE, cycle=5)
    assert process_cycle(means, config).valid
    means[0, 0, 2] = 10.0  # camera 1's slot of diode 1 clipped
    result = process_cycle(means, config)
    assert not result.valid and "diodes [1] saturate a chip" in result.reason, result.reason


def test_coplanar_diodes_are_refused_at_configuration():
    config, _, _ = reference_camera()
    flat = config.p_EL.copy()
    flat[:, 2] = 0.01
    with pytest.raises(ValueError, match="coplanar"):
        StereoCameraParameters(config.intrinsics, config.X_OK, flat)


@pytest.mark.parametrize("light_model, disturbances, adc_bits", [
    ("default", Disturbances(), 16), ("none", Disturbances.none(), 16), ("ideal", Disturbances.none(), 0),
    # The noise-free twin's camera: every disturbance of the default but its Gaussian noise.
    ("noise_free", Disturbances(noise_xy=0.0, noise_sum=0.0), 16)])
def test_one_light_model_vocabulary_and_one_factory(light_model, disturbances, adc_bits):
    """The scenario's camera.disturbances and the calibration's --noise name the same
    light models, built by one factory; the scenario's camera section selects them."""
    from optiguide.camera.parameters import stereo_camera_parameters
    from optiguide.cell import reference_cell
    from optiguide.control_diagram import make_camera_config
    from optiguide.kinematics import forward_kinematics
    from optiguide.reference import Q_REF
    from optiguide.scenario import load_scenario

    cell = reference_cell(forward_kinematics(Q_REF), [0.0, 1.0, 0.0])
    parameters = stereo_camera_parameters(cell, light_model)
    assert (parameters.disturbances, parameters.psd.adc_bits) == (disturbances, adc_bits)
    scenario = load_scenario("stationary", [f"camera.disturbances={light_model}", "camera.estimator=svd"])
    from_scenario = make_camera_config(scenario, cell)
    assert (from_scenario.disturbances, from_scenario.psd, from_scenario.estimator) == (
        parameters.disturbances, parameters.psd, "svd")
    with pytest.raises(ValueError, match="camera.disturbances"):
        load_scenario("stationary", ["camera.disturbances=off"])
    loud = stereo_camera_parameters(cell, "default", noise_scale=2.0)
    assert (loud.disturbances.noise_xy, loud.disturbances.noise_sum) == (0.09, 0.06)
    with pytest.raises(ValueError, match="light model must be one of"):
        stereo_camera_parameters(cell, "off")


def test_diode_out_of_view_makes_the_cycle_invalid():
    config, X_BE, X_BO = reference_camera()
    moved = X_BE.copy()
    moved[:3, 3] += X_BO[:3, :3] @ np.array([0.0, 0.0, 0.5])  # 0.5 m higher: off the chips
    camera, simulator, context = _camera_context(config, moved, X_BO)
    simulator.AdvanceTo(0.2008)
    assert camera.GetOutputPort("pose_valid").Eval(context)[0] == 0.0
    assert list(camera.GetOutputPort("cycle_counts").Eval(context)) == [2.0, 2.0]
    X_OE = camera.GetOutputPort("object_to_end_effector").Eval(context).GetAsMatrix4()
    np.testing.assert_array_equal(X_OE, np.eye(4), err_msg="no valid cycle yet: not a made-up pose")


def test_stationary_visual_error_lies_in_the_seeds_band():
    """Default noise, object and robot still, loop open, 60 s: within 1 mm and 1.5 deg
    (Fig. 7.1-7.2), and reaching at least half of that (not unrealistically clean)."""
    config, X_BE, X_BO = reference_camera()
    run = run_stationary(60.0, config, X_BE, X_BO, seed=0)
    assert run.valid.all() and len(run.times) == 600
    position, orientation = np.abs(run.errors[:, :3]).max(), np.abs(run.errors[:, 3:]).max()
    assert 0.5 <= position <= 1.0, f"max position error {position:.3f} mm"
    assert 0.75 <= orientation <= 1.5, f"max orientation error {orientation:.3f} deg"


def test_same_seed_same_run_other_seed_other_run():
    config, X_BE, X_BO = reference_camera()
    a = run_stationary(1.0, config, X_BE, X_BO, seed=3).errors
    b = run_stationary(1.0, config, X_BE, X_BO, seed=3).errors
    c = run_stationary(1.0, config, X_BE, X_BO, seed=4).errors
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


class _PoseProbe(LeafSystem):
    """Test-only: what a discrete update every millisecond sees of the cell (the true
    X_OE), kept in a list: the A/D of a camera that samples the cell each millisecond."""

    def __init__(self):
        super().__init__()
        self.seen = {}
        self._ee = self.DeclareAbstractInputPort("end_effector_pose", AbstractValue.Make(RigidTransform()))
        self._object = self.DeclareAbstractInputPort("object_pose", AbstractValue.Make(RigidTransform()))
        self.DeclarePeriodicDiscreteUpdateEvent(0.001, 0.0, self._update)

    def _update(self, context, discrete_state):
        X_OE = self._object.Eval(context).InvertAndCompose(self._ee.Eval(context)).GetAsMatrix4()
        self.seen[int(round(context.get_time() / 0.001))] = X_OE


def test_cycle_batches_equal_sampling_the_moving_cell_every_millisecond():
    """The camera evaluates a cycle's A/D samples after the cycle from the station's
    1 ms record: the result must be what sampling the cell at each millisecond gives.
    Reference: a 1 ms probe's view of the cell, fed sample by sample to the light model
    with the camera's noise, for every cycle of the object's approach to B at 50 mm/s
    (the robot at its home pose; the diodes come into view). Every cycle: in about one
    in six, k * 0.1 s and 100 k * 0.001 s differ in their last bit."""
    from optiguide.control_diagram import build_control_diagram
    from optiguide.scenario import load_scenario
    from optiguide.station import build_station

    scenario = load_scenario(Path(__file__).resolve().parents[1] / "diagrams" / "experiment1.yaml")
    camera_config = build_control_diagram(scenario, logging=False).systems["stereo_camera"].config
    builder = DiagramBuilder()
    station = build_station(scenario, slide_start_time=0.0, multiplexing=camera_config.multiplexing)
    cell = builder.AddNamedSystem("station", station.diagram)
    camera = builder.AddNamedSystem("stereo_camera", StereoCameraSystem(
        camera_config, seed=3, record_length=camera_config.multiplexing.record_samples))
    probe = builder.AddNamedSystem("probe", _PoseProbe())
    builder.Connect(cell.GetOutputPort("record.object_to_end_effector_samples"),
                    camera.GetInputPort("object_to_end_effector_samples"))
    builder.Connect(cell.GetOutputPort("robot.end_effector_pose"), probe.GetInputPort("end_effector_pose"))
    builder.Connect(cell.GetOutputPort("slide.object_pose"), probe.GetInputPort("object_pose"))
    builder.ExportInput(cell.GetInputPort("robot.position_commanded"), "position_commanded")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station.initialize(context, scenario.q_start)
    diagram.GetInputPort("position_commanded").FixValue(context, scenario.q_start)
    camera_context = camera.GetMyContextFromRoot(context)
    # Until the object is 5 mm short of B (C -> B at 50 mm/s).
    program = station.slide_trajectory
    last = next(n for n in range(400) if program.position(n * 0.1) >= -0.005)
    valid, misaligned_instants = 0, 0
    for cycle in range(last + 1):
        simulator.AdvanceTo((cycle + 1) * 0.1 + 0.0008)  # the camera reads 0.5 ms after the end
        misaligned_instants += (cycle + 1) * 0.1 != (100 * (cycle + 1)) * 0.001
        valid += camera.GetOutputPort("pose_valid").Eval(camera_context)[0] == 1.0
        sums, counts = np.zeros((2, 5, 3)), np.zeros(5)
        noise = np.random.default_rng([3, cycle]).standard_normal((100, 2, 3))
        for m in range(100):
            index = 100 * cycle + m
            slot, within = camera_config.multiplexing.slot_of_sample(index)
            if camera_config.multiplexing.is_settled(within):
                sums[:, slot] += sample(index * 0.001, index, probe.seen[index], camera_config, noise[m])
                counts[slot] += 1
        signals = camera.GetOutputPort("diode_signals").Eval(camera_context)
        np.testing.assert_allclose(signals[:30].reshape(2, 5, 3), sums / counts[None, :, None], rtol=0,
                                   atol=1e-9, err_msg=f"cycle {cycle}'s raw slot means (V)")
    first, final = probe.seen[100 * last], probe.seen[100 * last + 99]
    assert np.linalg.norm(final[:3, 3] - first[:3, 3]) > 1e-3, "E moves relative to O within a cycle"
    assert valid >= 3 and misaligned_instants >= 5, (valid, misaligned_instants)


@pytest.mark.parametrize("start, counts_after_first, counts_after_second", [
    (0.05, [1.0, 1.0], [2.0, 1.0]),    # starts mid-cycle: that cycle is partial, hence invalid
    (0.1003, [0.0, 0.0], [1.0, 0.0]),  # starts after cycle 0 ended, before its evaluation
])
def test_a_run_that_starts_late_counts_only_its_own_cycles(start, counts_after_first, counts_after_second):
    config, X_BE, X_BO = reference_camera(IDEAL, psd=PsdConfig(adc_bits=0))
    camera, simulator, context = _camera_context(config, X_BE, X_BO)
    context.SetTime(start)
    simulator.Initialize()
    simulator.AdvanceTo(0.1008)
    assert list(camera.GetOutputPort("cycle_counts").Eval(context)) == counts_after_first
    simulator.AdvanceTo(0.2008)
    assert list(camera.GetOutputPort("cycle_counts").Eval(context)) == counts_after_second
    assert camera.GetOutputPort("pose_valid").Eval(context)[0] == 1.0, "the first whole cycle is valid"


def test_a_colour_camera_needs_a_dark_interval_longer_than_its_settling():
    """camera.multiplexing colour: the dark interval (all diodes off, every cycle) must
    hold at least one settled sample to measure the background, and fit in the cycle."""
    from optiguide.camera.light_model import colour_sample

    config, X_BE, X_BO = reference_camera(multiplexing=Multiplexing(mode="colour"))
    schedule = config.multiplexing
    assert (schedule.dark_samples, schedule.first_settled_sample, schedule.frame_period) == (6, 4, 0.001)
    for dark in (0.004, 0.0045, 0.1):
        with pytest.raises(ValueError, match="dark_duration"):
            Multiplexing(mode="colour", dark_duration=dark)
    with pytest.raises(ValueError, match="multiplexing"):
        Multiplexing(mode="rainbow")
    with pytest.raises(TypeError, match="Multiplexing"):
        reference_camera(multiplexing="colour")  # the mode alone is not a schedule
    # A dark sample sees the background (and the decaying afterglow) only: a small sum.
    X_OE = np.linalg.inv(X_BO) @ X_BE
    assert schedule.is_dark(204) and schedule.measures_background(204) and not schedule.measures_background(203)
    dark, lit = (colour_sample(m, X_OE, config, np.zeros((2, 4, 3))) for m in (205, 206))
    assert np.all(dark[..., 2] < 0.5) and np.all(lit[..., 2] > 2.5)


@pytest.mark.parametrize("change, fragment", [
    (dict(minimum_signal=-1.0), "minimum_signal must be > 0"),
    (dict(nominal_distance=120.0), "nominal_distance is in metres"),
    (dict(p_EL_scale=1000.0), "p_EL is in metres"),
    (dict(X_OK_scale=1000.0), "position is in metres"),
    (dict(X_OK_shear=0.1), "must be a rigid transform"),
    (dict(afterglow_time_constant=-0.0015), "afterglow_time_constant must be a positive"),
    (dict(background_power=-0.05), "background_power must be finite and >= 0"),
])
def test_the_camera_parameters_refuse_unit_slips_and_impossible_values(change, fragment):
    """Found in review: each was taken without a word (with a negative minimum signal,
    diodes 0.5 m off the chips gave a "valid" made-up pose)."""
    import dataclasses

    from optiguide.errors import ConfigurationError

    config, _, _ = reference_camera()
    fields = {}
    if "p_EL_scale" in change:
        fields["p_EL"] = config.p_EL * change["p_EL_scale"]
    elif "X_OK_scale" in change:
        moved = config.X_OK[0].copy()
        moved[:3, 3] *= change["X_OK_scale"]
        fields["X_OK"] = (moved, config.X_OK[1])
    elif "X_OK_shear" in change:
        sheared = config.X_OK[0].copy()
        sheared[0, 1] += change["X_OK_shear"]
        fields["X_OK"] = (sheared, config.X_OK[1])
    elif set(change) <= {"afterglow_time_constant", "background_power"}:
        with pytest.raises(ConfigurationError, match=fragment):
            dataclasses.replace(config.disturbances, **change)
        return
    else:
        fields = change
    with pytest.raises(ConfigurationError, match=fragment):
        dataclasses.replace(config, **fields)
