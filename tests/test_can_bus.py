"""The CAN bus layer: frame sizes, the load budget, the SYNC of the control cycle, the
``buses:`` and ``emulators:`` sections of a rig file."""

from __future__ import annotations

import uuid

import pytest
from pydantic import BaseModel
from scripted_bus import SYNC, ScriptedBus

from hapticlab.clock import SimulatedClock
from hapticlab.config import ConfigError
from hapticlab.devices.can.bus import (
    BusLoad,
    BusOverloadError,
    CanBus,
    CanBusSection,
    Traffic,
    check_load,
    frame_bits,
    master_bus,
)
from hapticlab.devices.registry import register_backend
from hapticlab.devices.simulated.backends import SimulatedStageBackend
from hapticlab.rig import Rig


def test_frame_bits_with_worst_case_stuffing():
    # Davis et al. 2007 eq 3: 8-byte standard frame 135 bits, empty (SYNC) 55
    assert frame_bits(8) == 135
    assert frame_bits(0) == 55
    assert frame_bits(6) == 115
    assert frame_bits(8, extended=True) == 160
    with pytest.raises(ValueError, match="0..8"):
        frame_bits(9)


def test_budget_warns_above_70_and_refuses_above_90_percent_naming_the_devices():
    def load(rate: float) -> BusLoad:
        return BusLoad(
            "motion",
            1_000_000,
            [
                Traffic("SYNC", "SYNC", 0, rate),
                Traffic("stage_x1", "RPDO1", 8, rate),
                Traffic("stage_x2", "RPDO1", 8, rate),
                Traffic("stage_x1", "TPDO1", 6, rate),
                Traffic("stage_x2", "TPDO1", 6, rate),
            ],
        )

    # one 1 kHz cycle: 55 + 2 * 135 + 2 * 115 = 555 bits
    assert load(1000).bits_per_second == pytest.approx(555_000)
    assert check_load(load(1000)) is None
    message = check_load(load(1300))
    assert message is not None and "72.2 %" in message and "stage_x1" in message
    with pytest.raises(BusOverloadError, match=r"motion.*111.0 %.*stage_x1 .*stage_x2"):
        check_load(load(2000))


@pytest.mark.protocol
def test_cycle_sync_one_sync_per_cycle_shared_by_the_devices_on_the_bus():
    clock = SimulatedClock()
    with ScriptedBus([(SYNC, [])] * 11) as scripted:  # exactly 11 SYNCs (0x080, no data)
        bus = CanBus("motion", CanBusSection(channel="scripted"), clock, 1000.0, scripted.network)
        assert bus.cycle_sync("a") == 1  # a first call always starts a new SYNC
        assert bus.cycle_sync("b") == 2
        clock.sleep(1e-3)
        assert bus.cycle_sync("a") == 3  # the first reader starts the cycle
        assert bus.cycle_sync("b") == 3  # the second shares its SYNC
        clock.sleep(1e-3)
        assert bus.cycle_sync("b") == 4  # b first this time
        assert bus.cycle_sync("a") == 4
        assert bus.cycle_sync("a") == 5  # a second read in one cycle: a new SYNC
        clock.sleep(1e-3)
        for _ in range(3):  # a alone for a while (b's drive is being enabled, say)
            assert bus.cycle_sync("a") > 5
            clock.sleep(1e-3)
        assert bus.cycle_sync("b") == 9  # the latest SYNC is a cycle old: not shared
        clock.sleep(1e-3)
        assert bus.cycle_sync("a") == 10
        bus.forget("b")  # b's device (re)started: SYNCs sent before did not reach it
        assert bus.cycle_sync("b") == 11


class _Options(BaseModel):
    axis: int
    bus: str
    dlc: int = 8


class _CanLoadedStage(SimulatedStageBackend):
    """A simulated stage that declares CAN traffic, as a CAN backend does."""

    Options = _Options

    def __init__(self, options, context) -> None:
        super().__init__(SimulatedStageBackend.Options(axis=options.axis), context)
        bus = master_bus(context, options.bus)
        bus.use_sync(context.device)
        bus.declare(context.device, "RPDO1", options.dlc, context.rate_hz)
        bus.declare(context.device, "TPDO1", options.dlc, context.rate_hz)


def _rig_text(rate: float, bus: str = "motion", extra: str = "") -> str:
    channel = f"test-{uuid.uuid4().hex}"
    return f"""\
rig: budget
rate_hz: {rate}
simulation: {{participant: none}}
buses:
  motion: {{interface: virtual, channel: {channel}, bitrate: 1000000}}
{extra}devices:
  stage_x1: {{kind: stage, backend: can_loaded, options: {{axis: 0, bus: {bus}}}}}
  stage_x2: {{kind: stage, backend: can_loaded, options: {{axis: 1, bus: motion}}}}
  force: {{kind: force_sensor, backend: simulated}}
apparatus: {{motion_capture: null}}
"""


@pytest.fixture
def can_loaded():
    register_backend("stage", "can_loaded", _CanLoadedStage)


def test_rig_checks_the_budget_when_built(can_loaded):
    # 1 kHz: 55 + 4 * 135 = 595 bits per cycle, 59.5 %
    with Rig.from_text(_rig_text(1000), "rig.yaml") as rig:
        assert rig.warnings == []
    with Rig.from_text(_rig_text(1250), "rig.yaml") as rig:  # 74.4 %
        (warning,) = rig.warnings
        assert "bus 'motion': 74.4 %" in warning
    with pytest.raises(ConfigError) as err:
        Rig.from_text(_rig_text(1600), "rig.yaml")  # 95.2 %
    assert "rig.yaml:5: buses.motion:" in str(err.value)
    assert "95.2 %" in str(err.value) and "stage_x1" in str(err.value)


def test_unknown_bus_of_a_device_names_the_line_and_the_buses(can_loaded):
    with pytest.raises(ConfigError) as err:
        Rig.from_text(_rig_text(1000, bus="motoin"), "rig.yaml")
    text = str(err.value)
    assert "rig.yaml:7: devices.stage_x1:" in text
    assert "unknown bus 'motoin'; the rig defines: motion" in text


def test_bad_bus_and_emulator_entries_name_file_line_and_field(can_loaded):
    text = _rig_text(1000).replace("bitrate: 1000000", "bitrate: 2000000")
    with pytest.raises(ConfigError, match=r"rig.yaml:5: buses.motion.bitrate"):
        Rig.from_text(text, "rig.yaml")
    bad_kind = "emulators:\n  drive: {kind: cia403_drive, bus: motion}\n"
    with pytest.raises(ConfigError) as err:
        Rig.from_text(_rig_text(1000, extra=bad_kind), "rig.yaml")
    assert "rig.yaml:7: emulators.drive.kind: unknown emulator kind 'cia403_drive'" in str(
        err.value
    )
    assert "cia402_drive" in str(err.value)
    bad_bus = "emulators:\n  drive: {kind: cia402_drive, bus: nowhere}\n"
    with pytest.raises(ConfigError, match=r"rig.yaml:7: emulators.drive.bus: no bus 'nowhere'"):
        Rig.from_text(_rig_text(1000, extra=bad_bus), "rig.yaml")
