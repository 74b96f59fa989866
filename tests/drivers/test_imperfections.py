"""The simulated cell's imperfections: geometry drawn per cell, a measured arm state that is noisy and late while
the controller stays exact, an on-board force conversion off the true optics, and skin stops on reported forces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from calibration.force import ForceRecording, fit_force_calibration
from calibration.rig import indentation_plan
from drivers.arm.base import ImpedanceParams, StopCondition, pose
from drivers.arm.motion import rotation_log
from drivers.errors import ConfigError
from drivers.sim.arm import SimArm
from drivers.sim.imperfections import Imperfections
from drivers.sim.skin import SimulatedSkin
from drivers.sim.skin_forces import FactoryCalibration, ReportedForces
from drivers.sim.world import World
from drivers.skin import SkinConfig
from drivers.skin.base import DEFAULT_T_EE_SKIN, N_MODULES, nominal_module_positions
from drivers.skin.optics import FULL_SCALE_NORMAL_N
from drivers.skin.serial_skin import SerialSkin
from vtac.app.benches import perturbed_skin

TOUCH_Z = 0.04  # TCP height above the bare table (z = 0) from which the pads meet it within 4 mm
STIFF = ImpedanceParams(stiffness=(2000.0, 2000.0, 2000.0, 200.0, 200.0, 200.0))


def _connected(arm: SimArm) -> SimArm:
    arm.connect()
    arm.set_impedance(STIFF)
    return arm


def _session(arm: SimArm) -> list[object]:
    """A few commands on a bare table: a move, a skin-stopped press, a retreat; everything they report."""
    _connected(arm)
    out: list[object] = [arm.move_to(pose((0.55, 0.0, TOUCH_Z)), 0.1)]
    result = arm.press(StopCondition(depth=0.03, timeout=3.0, module_force_above=0.5, force_above=25.0), speed=0.02)
    out += [result.reason, result.depth, result.max_force, result.duration, result.state, result.trace["force"]]
    out += [arm.module_forces(), arm.move_to(pose((0.55, 0.02, TOUCH_Z + 0.02)), 0.1), arm.state()]
    return out


def _same(a: object, b: object) -> bool:
    if hasattr(a, "T_base_ee"):  # ArmState: every field but the host's clock
        return all(_same(getattr(a, f), getattr(b, f)) for f in ("time_s", "T_base_ee", "wrench", "T_base_ee_commanded", "fault"))
    if isinstance(a, np.ndarray):
        return np.array_equal(a, np.asarray(b))
    return a == b


# ------------------------------------------------------------------------------------------------ the amounts


def test_perfect_is_today_bit_for_bit() -> None:
    perfect = Imperfections.perfect()
    assert all(v == 0 for v in perfect.__dict__.values())
    assert np.array_equal(perfect.true_module_positions(3), nominal_module_positions())
    assert np.array_equal(perfect.true_T_ee_skin(3), DEFAULT_T_EE_SKIN)
    assert perfect.skin_options() == {"factory_error": 0.0}
    today = _session(SimArm(World(), seed=2))
    with_options = _session(SimArm(World(), seed=2, **perfect.arm_options(3), stop_forces=None))
    assert all(_same(a, b) for a, b in zip(today, with_options, strict=True))
    # The skin: counts and on-board forces as before.
    a, b = SimulatedSkin(seed=4), SimulatedSkin(seed=4, **perfect.skin_options())
    for (counts_a, status_a, forces_a), (counts_b, status_b, forces_b) in zip(
        (a.sample(0.1), a.sample(0.2)), (b.sample(0.1), b.sample(0.2)), strict=True
    ):
        assert np.array_equal(counts_a, counts_b) and status_a == status_b and np.array_equal(forces_a, forces_b)


def test_default_geometry_is_the_documented_amount_and_one_per_cell_seed() -> None:
    imperfect = Imperfections.default()
    nominal = nominal_module_positions()
    positions = imperfect.true_module_positions(7)
    offsets = np.linalg.norm(positions[:, :2] - nominal[:, :2], axis=1)
    assert offsets.max() <= 2e-3 and offsets.max() > 1.5e-3  # uniform over a 2 mm disc: 36 modules reach its rim
    assert 1.0e-3 < math.sqrt(np.mean(offsets**2)) < 1.8e-3  # rms of a uniform disc of radius R: R / sqrt(2)
    assert np.abs(positions[:, 2] - nominal[:, 2]).max() <= 0.2e-3
    T = imperfect.true_T_ee_skin(7)
    assert np.linalg.norm(T[:3, 3] - DEFAULT_T_EE_SKIN[:3, 3]) == pytest.approx(1e-3)
    tilt = math.degrees(math.acos(np.clip(T[2, 2], -1, 1)))
    assert 0.3 < tilt < 0.75  # 0.5 deg about an in-plane axis, then a yaw within 0.5 deg
    # Deterministic per cell seed, different between cells, and vtac.app.benches' draw.
    assert np.array_equal(imperfect.true_module_positions(7), positions)
    assert not np.allclose(imperfect.true_module_positions(8), positions)
    truth = perturbed_skin(7)
    assert np.array_equal(truth.module_positions_skin, positions) and np.array_equal(truth.T_ee_skin, T)
    options = imperfect.arm_options(7)
    assert np.array_equal(options["true_module_positions"], positions)
    assert options["pose_noise_std"] == pytest.approx((1.5e-5, math.radians(0.002)))
    assert options["measurement_latency_s"] == pytest.approx(1e-3) and options["wrench_noise_std"] == (0.1, 0.01)
    stop = imperfect.stop_forces(3)
    assert stop.gains is not None
    np.testing.assert_array_equal(stop.gains, SimulatedSkin(seed=3, **imperfect.skin_options()).factory_calibration.gains)


def test_amounts_are_checked() -> None:
    with pytest.raises(ConfigError):
        Imperfections(pose_noise_mm=-1.0)
    with pytest.raises(ConfigError):
        Imperfections(latency_ms=math.nan)
    with pytest.raises(ConfigError):
        Imperfections(optics_error=0.6)
    with pytest.raises(ConfigError):
        SimArm(measurement_latency_s=-0.001)
    with pytest.raises(ConfigError):
        SimulatedSkin(factory_error=-0.1)


# ------------------------------------------------------------------------------------------------ the arm


def test_pose_noise_is_the_asked_std_and_the_controller_stays_exact() -> None:
    sigma_p, sigma_r = 2e-5, math.radians(0.01)
    noisy = SimArm(World(), seed=3, pose_noise_std=(sigma_p, sigma_r))
    exact = SimArm(World(), seed=3)
    # The same commands: the physics, the presses' outcome and the pads' forces are identical.
    a, b = _session(noisy), _session(exact)
    for i in (1, 2, 3, 4, 6, 7):
        assert _same(a[i], b[i])
    assert np.array_equal(noisy._x, exact._x) and np.array_equal(noisy.T_base_skin(), exact.T_base_skin())
    # The reported pose: white noise of the asked std about the true one, drawn once per cycle.
    assert noisy.state().T_base_ee.tolist() == noisy.state().T_base_ee.tolist()
    true = exact.state().T_base_ee
    positions, rotations = [], []
    for _ in range(4000):
        noisy.step(1)
        exact.step(1)
        measured, true = noisy.state().T_base_ee, exact.state().T_base_ee
        positions.append(measured[:3, 3] - true[:3, 3])
        rotations.append(rotation_log(measured[:3, :3] @ true[:3, :3].T))
    positions_a, rotations_a = np.array(positions), np.array(rotations)
    np.testing.assert_allclose(positions_a.std(axis=0), sigma_p, rtol=0.06)
    np.testing.assert_allclose(rotations_a.std(axis=0), sigma_r, rtol=0.06)
    assert np.abs(positions_a.mean(axis=0)).max() < 4 * sigma_p / math.sqrt(4000)
    assert abs(np.corrcoef(positions_a[:-1, 0], positions_a[1:, 0])[0, 1]) < 0.06  # white
    assert np.array_equal(noisy._x, exact._x)


@pytest.mark.parametrize("cycles", [1, 3])
def test_latency_delays_the_measured_state_by_whole_cycles(cycles: int) -> None:
    late = SimArm(World(), measurement_latency_s=cycles * 1e-3, coasting=False)
    now = SimArm(World(), coasting=False)
    for arm in (late, now):
        _connected(arm).move_to(pose((0.55, 0.0, TOUCH_Z)), 0.1)
    # A step of the setpoint into the table: the pose and the contact wrench both respond.
    trace: dict[str, list[np.ndarray]] = {"late": [], "now": []}
    for arm, name in ((late, "late"), (now, "now")):
        arm.set_setpoint(pose((0.55, 0.003, TOUCH_Z - 0.01)))
        for _ in range(120):
            arm.step(1)
            state = arm.state()
            trace[name].append(np.concatenate([state.T_base_ee[:3, 3], state.wrench, [state.time_s]]))
    late_a, now_a = np.array(trace["late"]), np.array(trace["now"])
    assert np.array_equal(late_a[:, -1], now_a[:, -1])  # stamped on arrival: the same clock
    assert np.array_equal(late_a[cycles:, :9], now_a[:-cycles, :9])  # pose and wrench, exactly k cycles late
    assert np.abs(now_a[:, 5]).max() > 1.0 and not np.array_equal(late_a[:, :9], now_a[:, :9])
    assert np.array_equal(late._x, now._x)  # the physics does not see its measurement's delay


def test_coasting_keeps_the_draws_and_stops_of_stepping_with_noise_and_latency() -> None:
    def run(coasting: bool) -> tuple[list[object], object]:
        arm = SimArm(World(), seed=4, wrench_noise_std=(0.3, 0.03), measurement_latency_s=0.002,
                     pose_noise_std=(1e-5, 1e-4), coasting=coasting)
        _connected(arm)
        results: list[object] = []
        for force_above in (0.9, 1.2, 30.0):  # the first two trip on the noise of the free-space approach
            arm.move_to(pose((0.55, 0.0, TOUCH_Z + 0.05)), 0.1)
            r = arm.press(StopCondition(depth=0.08, timeout=5.0, force_above=force_above, module_force_above=0.5), speed=0.02)
            results += [r.reason, r.depth, r.max_force, r.duration, r.trace["force"]]
        return results, (arm.state(), arm.cycles_coasted)

    coasted, (state_c, n_coasted) = run(True)
    stepped, (state_s, n_stepped) = run(False)
    assert n_coasted > 5000 and n_stepped == 0
    assert coasted[0] == "force" and coasted[5] == "force" and coasted[10] == "module_force"
    for a, b in zip(coasted, stepped, strict=True):
        if isinstance(a, str):
            assert a == b
        else:
            np.testing.assert_allclose(np.asarray(a, dtype=float), np.asarray(b, dtype=float), atol=1e-12)
    assert np.array_equal(state_c.wrench, state_s.wrench)  # the same noise draws, in the same order
    np.testing.assert_allclose(state_c.T_base_ee, state_s.T_base_ee, atol=1e-12)


# ------------------------------------------------------------------------------------------------ the skin


def _random_loads(rng: np.random.Generator, n: int) -> np.ndarray:
    """Loads inside the optics' full scale on every module: (n, 36, 3) N."""
    loads = np.empty((n, N_MODULES, 3))
    loads[..., 2] = -rng.uniform(0.5, 9.0, (n, N_MODULES))
    loads[..., :2] = rng.uniform(-1, 1, (n, N_MODULES, 2)) * np.minimum(2.5, 0.8 * -loads[..., 2:3])
    return loads


def test_factory_error_offsets_streamed_forces_and_a_fit_on_counts_recovers_them() -> None:
    seed, error = 6, 0.05
    loads = _random_loads(np.random.default_rng(1), 60)
    k = [0]
    skins = {e: SimulatedSkin(lambda: loads[k[0]], seed=seed, noise_counts=0.0, factory_error=e) for e in (0.0, error)}
    assert isinstance(skins[error].factory_calibration, FactoryCalibration)
    samples: dict[float, list[tuple[np.ndarray, int, np.ndarray]]] = {0.0: [], error: []}
    for k[0] in range(len(loads)):
        for e, skin in skins.items():
            samples[e].append(skin.sample(0.0))
    counts = {e: np.array([s[0] for s in samples[e]]) for e in samples}
    streamed = {e: np.array([s[2] for s in samples[e]]) for e in samples}
    assert np.array_equal(counts[0.0], counts[error])  # counts: the true optics, whatever the conversion
    relative = np.linalg.norm(streamed[error] - loads, axis=-1) / np.linalg.norm(loads, axis=-1)
    assert math.sqrt(np.mean(relative**2)) == pytest.approx(error, rel=0.15)
    assert np.abs(streamed[0.0] - loads).max() < 0.05  # the exact inverse: rounding only
    # reported_forces: what the device streams, without noise (here there is none)
    np.testing.assert_allclose(skins[error].reported_forces(loads[5]), streamed[error][5], atol=0.01)
    np.testing.assert_array_equal(ReportedForces(seed, factory_error=error, quantize=True)(loads[5]), streamed[error][5])

    # A force calibration fitted on counts (calibration.force) against a reference does not see the error.
    device = SimulatedSkin(seed=seed, factory_error=error)
    plan = indentation_plan(trials_per_module=8, steps_per_trial=10, seed=3)
    step = [0]
    device.force_source = lambda: plan.loads[step[0]]
    recorded = []
    for step[0] in range(plan.n_steps):
        recorded.append(device.sample(step[0] * 0.005)[0])
    recording = ForceRecording(
        serial_number=device.model.serial_number, counts=np.array(recorded), reference_forces=plan.loads,
        loaded_module=plan.loaded_module, trial=plan.trial, time_s=np.arange(plan.n_steps) * 0.005,
        reference_wrench=np.concatenate([plan.loads.sum(axis=1), np.zeros((plan.n_steps, 3))], axis=1),
        procedure={"name": "test"},
    )
    calibration = fit_force_calibration(recording).calibration
    fresh_plan = indentation_plan(trials_per_module=2, steps_per_trial=8, seed=11)
    frames = np.flatnonzero(fresh_plan.loaded_module >= 0)
    loaded = fresh_plan.loaded_module[frames]
    fresh = fresh_plan.loads[frames, loaded]  # (n, 3): the loaded module's load
    fresh_counts = device.model.force_to_counts(fresh_plan.loads[frames])
    factory = device.factory_calibration.counts_to_force(fresh_counts)[np.arange(len(frames)), loaded]
    fitted = calibration.counts_to_force(fresh_counts)[np.arange(len(frames)), loaded]
    factory_error, fitted_error = (np.linalg.norm(f - fresh, axis=1) for f in (factory, fitted))
    load_rms = math.sqrt(np.mean(np.sum(fresh**2, axis=1)))
    assert math.sqrt(np.mean(factory_error**2)) / load_rms == pytest.approx(error, rel=0.3)
    # The fit's typical error is a fraction of the factory's; a few loads at the edge of the calibrated range
    # extrapolate worse (docs/calibration.md: worst 1.6 N), so the median and the bulk, not the maximum.
    assert np.median(fitted_error) < 0.03 and np.median(fitted_error) < np.median(factory_error) / 4
    assert np.mean(fitted_error < factory_error) > 0.8


def test_reported_forces_clip_beyond_full_scale_and_keep_dead_modules_at_zero() -> None:
    reported = ReportedForces(2, factory_error=0.05, dead_modules=(4,))
    forces = np.zeros((N_MODULES, 3))
    forces[:, 2] = -2.0
    forces[10, 2] = -40.0  # beyond full scale: the cap bottoms out, the counts clip
    out = reported(forces)
    assert out[4].tolist() == [0.0, 0.0, 0.0]
    assert -40.0 < out[10, 2] < -FULL_SCALE_NORMAL_N  # the optics saturate, far below the true load
    np.testing.assert_allclose(np.delete(out, [4, 10], axis=0), np.delete(reported.through_counts(forces), [4, 10], axis=0),
                               atol=1e-9)
    assert ReportedForces.from_options({"seed": 2, "factory_error": 0.05, "noise_counts": 3.0}).gains is not None
    assert ReportedForces(2)(forces[:3].repeat(12, axis=0)).shape == (N_MODULES, 3)


def test_arm_stops_on_the_forces_the_skin_streams_through_the_serial_driver() -> None:
    """A held press: the arm's stop forces and the decoded stream agree to the noise; the pad forces do not."""
    seed, error, threshold = 5, 0.1, 0.6
    arm = _connected(SimArm(World(), stop_forces=ReportedForces(seed, factory_error=error)))
    arm.move_to(pose((0.55, 0.0, TOUCH_Z)), 0.1)
    device = SimulatedSkin(arm.module_forces, seed=seed, factory_error=error, rate_hz=100)
    url = device.start_pty()
    try:
        with SerialSkin(SkinConfig(type="serial", url=url, content="counts+forces", rate_hz=100, timeout=2.0)) as skin:
            result = arm.press(StopCondition(depth=0.03, timeout=3.0, module_force_above=threshold), speed=0.01)
            assert result.reason == "module_force"
            skin.wait_frames(5, timeout=5.0)  # frames sampled while the press ran
            frames = skin.wait_frames(40, timeout=5.0)
    finally:
        device.close()
    true_forces = arm.module_forces()
    stop_forces = ReportedForces(seed, factory_error=error)(true_forces)
    assert np.linalg.norm(stop_forces, axis=1).max() > threshold  # what stopped the press
    streamed = np.mean([f.forces for f in frames], axis=0)
    noise_level = np.std([f.forces for f in frames], axis=0).max()
    assert np.abs(streamed - stop_forces).max() < max(5 * noise_level / math.sqrt(len(frames)), 0.01) + 0.006
    assert np.abs(streamed - true_forces).max() > 0.04  # the pad forces are off the stream by the factory error


def test_unpaced_skin_stops_see_one_sample_per_skin_period() -> None:
    """With stop_period_s the skin stop is checked at the skin's sample times only: later, never earlier, by
    less than one period; the force stops stay checked every cycle."""
    stop = StopCondition(depth=0.03, timeout=3.0, module_force_above=0.6)

    def press(**options: object) -> tuple[float, float]:
        arm = _connected(SimArm(World(), stop_forces=ReportedForces(5), **options))  # type: ignore[arg-type]
        arm.move_to(pose((0.55, 0.0, TOUCH_Z)), 0.1)
        t0 = arm.state().time_s
        result = arm.press(stop, speed=0.01)
        assert result.reason == "module_force"
        return result.state.time_s - t0, result.depth

    def on_sample_grid(elapsed: float, period: float) -> bool:
        """A sample at the first cycle, then at the first cycle at or after every multiple of the period."""
        return abs(elapsed - 0.001) < 1e-6 or (elapsed + 1e-6) % period < 0.001 + 2e-6

    every_cycle, depth = press()
    assert not (on_sample_grid(every_cycle, 0.017) and on_sample_grid(every_cycle, 0.023))  # the test can tell
    for period in (0.017, 0.023):  # a 59 Hz and a 43 Hz skin: wide windows to land in
        sampled, sampled_depth = press(stop_period_s=period)
        assert on_sample_grid(sampled, period), (sampled, period)
        assert every_cycle <= sampled < every_cycle + period + 0.0015
        assert depth <= sampled_depth < depth + 0.01 * (period + 0.0015) + 1e-4  # press speed x the delay
    with pytest.raises(ConfigError, match="stop_period_s"):
        SimArm(World(), stop_period_s=0.0)


def test_a_skin_in_its_own_process_streams_its_factory_error() -> None:
    """SkinProcess hands factory_error to the device in the child; ReportedForces.from_options says what it streams."""
    from drivers.sim.skin_process import ForceBoard, SkinProcess

    forces = np.zeros((N_MODULES, 3))
    forces[:, 2] = -np.linspace(0.5, 4.0, N_MODULES)
    forces[:, 0] = 0.3
    board = ForceBoard()
    board.write(forces)
    process = SkinProcess(board, seed=9, factory_error=0.1, noise_counts=0.0, rate_hz=100)
    try:
        url = process.start_pty()
        with SerialSkin(SkinConfig(type="serial", url=url, content="counts+forces", rate_hz=100, timeout=2.0)) as skin:
            frames = skin.wait_frames(3, timeout=10.0)
    finally:
        process.close()
        board.close()
    expected = ReportedForces.from_options(process.options)(forces)
    for frame in frames:
        assert frame.forces is not None
        np.testing.assert_allclose(frame.forces, expected, atol=0.01)  # the ADC's rounding
        assert np.array_equal(frame.counts, process.model.force_to_counts(forces))
    assert np.abs(frames[0].forces - forces).max() > 0.05
