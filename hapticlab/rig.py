"""Rig files: which devices form the apparatus, with which backends (``docs/rig-files.md``).

A rig file is YAML with the sections of :class:`RigFile`. :meth:`Rig.load`
validates it (every error is a :class:`~hapticlab.config.ConfigError` with
file, line and field), looks up each device's backend in the registry,
validates the backend's options against its ``Options`` model and builds the
device front-ends, all sharing one clock and one
:class:`~hapticlab.devices.registry.BackendContext`. Nothing is opened before
:meth:`Rig.bring_up`.

The rig is built from explicit objects: its simulated world (:attr:`Rig.world`,
None on a real rig), its emulators (:attr:`Rig.emulators`) and its devices.
It knows no simulation code: backends, emulators and the world are looked up
by name in the registries of :mod:`hapticlab.devices.registry` and imported
only when the file names them.
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from hapticlab.apparatus.config import ApparatusSection, SafetySection
from hapticlab.clock import Clock, make_clock
from hapticlab.config import ConfigError, YamlSource, load_yaml, parse_yaml, validate
from hapticlab.config.types import RateHz, real
from hapticlab.devices.backends import RigCheck, WorldUser
from hapticlab.devices.can.bus import (
    BusOverloadError,
    CanBusSection,
    check_load,
    rig_bus_loads,
)
from hapticlab.devices.force_sensor import ForceSensor
from hapticlab.devices.lifecycle import Device, DeviceError, DeviceFault
from hapticlab.devices.motion_capture import MotionCapture
from hapticlab.devices.registry import (
    DEFAULT_WORLD,
    EMULATOR_KINDS,
    WORLDS,
    BackendContext,
    UnknownBackendError,
    backend_class,
    grid_context,
    known_backends,
)
from hapticlab.devices.screen import ParticipantScreen
from hapticlab.devices.stage import ServoStage
from hapticlab.registry import UnknownChoiceError

DeviceKind = Literal["stage", "force_sensor", "motion_capture", "display"]

DEFAULT_RIG = Path(__file__).resolve().parent / "data" / "simulated.yaml"
"""The simulated rig, shipped as package data; ``devices/simulated.yaml`` of the
source tree is a copy of it for users of a checkout (a test keeps the two equal)."""

TravelLimit = real(ge=-2.0, le=2.0)
"""A software travel limit of a stage, m."""

_FRONT_ENDS: dict[str, type[Device]] = {
    "stage": ServoStage,
    "force_sensor": ForceSensor,
    "motion_capture": MotionCapture,
    "display": ParticipantScreen,
}


def default_rig_path() -> Path:
    """The rig used when none is given: the simulated rig shipped with the package.

    It is the same file in a source checkout and after ``pip install .``, so
    commands without ``--rig`` work from any folder.

    Raises
    ------
    FileNotFoundError
        The package data is missing (a broken installation).
    """
    if DEFAULT_RIG.is_file():
        return DEFAULT_RIG
    raise FileNotFoundError(
        f"no default rig file: the package data {DEFAULT_RIG} is missing (reinstall "
        "hapticlab); give a rig file (--rig RIG.yaml)"
    )


# ---------------------------------------------------------------------------- schema
class DeviceEntry(BaseModel):
    """One entry of the ``devices:`` section.

    Attributes
    ----------
    kind : {"stage", "force_sensor", "motion_capture", "display"}
    backend : str
        Backend name in the registry (entry points of the kind's group).
    options : dict
        The backend's options, validated against its ``Options`` model.
    travel : (float, float) or None
        Software travel limits of a stage, m (only for stages; None: the
        stage default, ±0.2 m).
    emulator : str or None
        An entry of the ``emulators:`` section that serves this device over a
        network: the rig puts the address the emulator bound (its
        ``endpoint()``, e.g. ``host`` and ``port``) into the device's options
        before it builds the backend, so an emulator may listen on port 0 and
        the backend knows only a host and a port.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: DeviceKind
    backend: str = Field(min_length=1)
    options: dict[str, Any] = Field(default_factory=dict)
    travel: tuple[TravelLimit, TravelLimit] | None = None
    emulator: str | None = Field(None, min_length=1)


class LoopSection(BaseModel):
    """The ``loop:`` section: where the control cycle runs (``docs/control-loop.md``).

    Attributes
    ----------
    process : bool
        Run the control cycle (stages, force sensor, supervisor, admittance) in
        a process of its own, exchanging samples and commands with the main
        process through shared-memory rings (:mod:`hapticlab.protocols.loop_host`).
        Needs ``clock: realtime``. Default False: the loop runs in the main process.
    priority : int
        ``SCHED_FIFO`` priority of the loop process (1-99; refused without
        rtprio limits: the loop then runs at normal priority and says so).
    cpu : int or None
        Pin the loop process to this CPU (``os.sched_setaffinity``), e.g. a core
        isolated with ``isolcpus``; None: any CPU.
    lock_memory : bool
        ``mlockall`` in the loop process (no page fault in a cycle).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    process: bool = False
    priority: int = Field(80, ge=1, le=99)
    cpu: int | None = Field(None, ge=0)
    lock_memory: bool = True


RigPart = Literal["all", "loop", "host", "auto"]
"""Which devices a :class:`Rig` builds: ``all``; ``loop``: the emulators, the world,
the stages and the force sensor (in the loop process); ``host``: the other devices
(in the main process, beside a loop process); ``auto``: ``host`` when the file's
``loop.process`` is set, else ``all``."""


class RigFile(BaseModel):
    """Schema of a rig file (top level). Unknown fields are errors.

    Attributes
    ----------
    rig : str
        Name of the rig (stored in session files).
    clock : {"simulated", "realtime"}
        Clock of the session: simulated time runs as fast as it computes.
    rate_hz : float
        Control-loop rate, Hz.
    apparatus : ApparatusSection
    safety : SafetySection
    simulation : dict or None
        The simulated world's settings: ``world`` names the world in
        :data:`~hapticlab.devices.registry.WORLDS` (default ``simulated``), the
        other keys are validated by that world's ``Options`` model.
    buses : dict or None
        CAN buses by name (:class:`hapticlab.devices.can.bus.CanBusSection`).
    emulators : dict or None
        Emulators started before the devices (:class:`EmulatorEntry`).
    loop : LoopSection
        Where the control cycle runs.
    devices : dict of str to DeviceEntry
        The devices by name, in file order.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    rig: str = Field(min_length=1)
    clock: Literal["simulated", "realtime"] = "simulated"
    rate_hz: RateHz = 1000.0
    apparatus: ApparatusSection = ApparatusSection()
    safety: SafetySection = SafetySection()
    simulation: dict[str, Any] | None = None
    buses: dict[str, dict[str, Any]] | None = None
    emulators: dict[str, dict[str, Any]] | None = None
    loop: LoopSection = LoopSection()
    devices: dict[str, DeviceEntry]


class EmulatorEntry(BaseModel):
    """One entry of the ``emulators:`` section.

    Attributes
    ----------
    kind : str
        One of :data:`~hapticlab.devices.registry.EMULATOR_KINDS`.
    bus : str or None
        The ``buses:`` entry it sits on (CAN emulators).
    options : dict
        The emulator's options, validated against its ``Options`` model.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: str = Field(min_length=1)
    bus: str | None = None
    options: dict[str, Any] = Field(default_factory=dict)


class _NoOptions(BaseModel):
    """Options of a backend class that declares none."""

    model_config = ConfigDict(extra="forbid")


def _world_class(spec: RigFile, source: YamlSource) -> type:
    """The world class named by ``simulation.world`` (default: :data:`DEFAULT_WORLD`)."""
    name = (spec.simulation or {}).get("world", DEFAULT_WORLD)
    path = ("simulation", "world") if source.get(("simulation", "world")) is not None else ()
    try:
        return WORLDS.load(name)
    except UnknownChoiceError:
        raise source.error(
            path or ("simulation",), f"unknown simulated world {name!r}", list(WORLDS.names())
        ) from None
    except ImportError as exc:
        raise source.error(
            path or ("simulation",),
            f"cannot check this section: the simulated world is unavailable ({exc})",
        ) from exc


def _simulation_section(spec: RigFile, source: YamlSource) -> BaseModel | None:
    if spec.simulation is None:
        return None
    options_cls = getattr(_world_class(spec, source), "Options", None) or _NoOptions
    raw = {k: v for k, v in spec.simulation.items() if k != "world"}
    return validate(options_cls, raw, source, ("simulation",))


def _buses_section(spec: RigFile, source: YamlSource) -> dict[str, Any]:
    return {
        name: validate(CanBusSection, entry, source, ("buses", name))
        for name, entry in (spec.buses or {}).items()
    }


def _emulators_section(
    spec: RigFile, source: YamlSource, buses: dict[str, Any]
) -> dict[str, tuple[type, Any, str | None]]:
    """Emulator name -> (class, validated options, bus name)."""
    out: dict[str, tuple[type, Any, str | None]] = {}
    for name, raw in (spec.emulators or {}).items():
        path = ("emulators", name)
        entry = validate(EmulatorEntry, raw, source, path)
        try:
            cls = EMULATOR_KINDS.load(entry.kind)
        except UnknownChoiceError:
            raise source.error(
                (*path, "kind"), f"unknown emulator kind {entry.kind!r}", sorted(EMULATOR_KINDS)
            ) from None
        if entry.bus is not None and entry.bus not in buses:
            raise source.error(
                (*path, "bus"),
                f"no bus {entry.bus!r} in the buses section",
                list(buses) or ["no bus defined"],
            )
        options_cls = getattr(cls, "Options", None) or _NoOptions
        options = validate(options_cls, entry.options, source, (*path, "options"))
        out[name] = (cls, options, entry.bus)
    return out


def _check_apparatus(spec: RigFile, source: YamlSource) -> None:
    """The apparatus section names existing devices of the right kind."""
    app = spec.apparatus
    refs: list[tuple[tuple, str, str]] = [
        (("apparatus", "stages", i), name, "stage") for i, name in enumerate(app.stages)
    ]
    refs.append((("apparatus", "force_sensor"), app.force_sensor, "force_sensor"))
    if app.motion_capture is not None:
        refs.append((("apparatus", "motion_capture"), app.motion_capture, "motion_capture"))
    screens = [n for n, e in spec.devices.items() if e.kind == "display"]
    if len(screens) > 1:
        raise source.error(
            ("devices", screens[1], "kind"),
            f"a rig has at most one display, {screens[0]!r} is one already",
        )
    for path, name, kind in refs:
        allowed = [n for n, e in spec.devices.items() if e.kind == kind]
        given = source.get(path) is not None
        default = "" if given else " (the default)"
        at = path if given else ("devices",)  # a default is wrong where the devices are
        allowed = allowed or [f"no {kind} device defined"]
        entry = spec.devices.get(name)
        if entry is None:
            problem = f"no device {name!r}{default} in the devices section"
            raise source.error(path, problem, allowed, at)
        if entry.kind != kind:
            problem = f"device {name!r}{default} is a {entry.kind}, not a {kind}"
            raise source.error(path, problem, allowed, at)


def _check_entry(
    name: str, entry: DeviceEntry, source: YamlSource, emulators: dict[str, tuple]
) -> None:
    path = ("devices", name)
    if entry.emulator is not None and entry.emulator not in emulators:
        raise source.error(
            (*path, "emulator"),
            f"no emulator {entry.emulator!r} in the emulators: section",
            sorted(emulators),
        )
    if entry.travel is not None:
        if entry.kind != "stage":
            raise source.error(
                (*path, "travel"), f"only stages have travel, this is a {entry.kind}"
            )
        if not entry.travel[0] < entry.travel[1]:
            raise source.error(
                (*path, "travel"), f"must be [min, max] with min < max, got {list(entry.travel)}"
            )


def _backend(
    name: str, entry: DeviceEntry, source: YamlSource, spec: RigFile, sections: dict[str, Any]
) -> tuple[type, BaseModel]:
    """The backend class of a device and its validated options.

    A backend class with the capability
    :class:`~hapticlab.devices.backends.RigCheck` checks its options against
    the rest of the rig (the loop rate, the other sections) here, when the
    file is loaded, before anything is built.
    """
    path = ("devices", name, "backend")
    try:
        cls = backend_class(entry.kind, entry.backend)
    except UnknownBackendError as exc:
        known = known_backends(entry.kind) or ["none installed"]
        raise source.error(path, f"unknown {entry.kind} backend {entry.backend!r}", known) from exc
    except Exception as exc:  # noqa: BLE001 - a broken entry point is a setup problem
        raise source.error(
            path, f"{entry.kind} backend {entry.backend!r} cannot be loaded: {exc!r}"
        ) from exc
    options_cls = getattr(cls, "Options", None) or _NoOptions
    options = validate(options_cls, entry.options, source, ("devices", name, "options"))
    if isinstance(cls, RigCheck):
        try:
            cls.check_in_rig(options, float(spec.rate_hz), sections)
        except ValueError as exc:
            raise source.error(("devices", name, "options"), str(exc)) from exc
    return cls, options


def parse_rig(
    source: YamlSource,
) -> tuple[RigFile, dict[str, Any], dict[str, tuple[type, Any]], dict[str, tuple]]:
    """Validate a parsed rig file completely, without building anything.

    Returns
    -------
    spec : RigFile
    sections : dict
        ``"apparatus"``, ``"safety"`` and (when present) ``"simulation"``
        as validated models: the ``sections`` of the backend context.
    backends : dict
        Device name -> (backend class, validated options).
    emulators : dict
        Emulator name -> (class, validated options, bus name or None).

    Raises
    ------
    ConfigError
    """
    spec = validate(RigFile, source.data, source)
    sections: dict[str, Any] = {"apparatus": spec.apparatus, "safety": spec.safety}
    simulation = _simulation_section(spec, source)
    if simulation is not None:
        sections["simulation"] = simulation
    buses = _buses_section(spec, source)
    if buses:
        sections["buses"] = buses
    emulators = _emulators_section(spec, source, buses)
    for name, entry in spec.devices.items():
        _check_entry(name, entry, source, emulators)
    _check_apparatus(spec, source)
    if spec.loop.process and spec.clock != "realtime":
        raise source.error(
            ("loop", "process"),
            "a loop process needs clock: realtime (a simulated clock keeps the loop "
            "in the main process)",
        )
    backends = {
        name: _backend(name, entry, source, spec, sections) for name, entry in spec.devices.items()
    }
    return spec, sections, backends, emulators


def loop_device_names(spec: RigFile) -> tuple[str, ...]:
    """The devices of the control cycle: the two stages and the force sensor."""
    return (*spec.apparatus.stages, spec.apparatus.force_sensor)


# ---------------------------------------------------------------------------- rig
class Rig:
    """The devices of a rig file, built and ready to bring up.

    Use :meth:`load`; a ``Rig`` is a context manager that shuts every device
    down on exit.

    Attributes
    ----------
    path : Path or None
        The rig file (None when built from text).
    spec : RigFile
        The validated file.
    source : YamlSource
        The parsed file with the positions of its fields.
    text : str
        The YAML text as read (stored in session files).
    clock : Clock
        The clock shared by all devices.
    context : BackendContext
        The context the backends were built with: every backend got
        ``context.for_device(name)``, which shares ``sections``, ``shared``,
        ``world`` and ``emulators``.
    world : object or None
        The simulated world (:data:`~hapticlab.devices.registry.WORLDS`), built
        before the emulators and devices when the file has a ``simulation:``
        section or a backend or emulator runs on a world
        (:class:`~hapticlab.devices.backends.WorldUser`); None on a real rig.
    emulators : dict of str to object
        The started emulators by name, in file order (``context.emulators``).
    devices : dict of str to Device
        Front-ends by name, in file order.
    """

    def __init__(
        self,
        source: YamlSource,
        clock: Clock | None = None,
        path: Path | None = None,
        keep_going: bool = False,
        part: RigPart = "all",
    ) -> None:
        spec, sections, backends, emulators = parse_rig(source)
        if part == "auto":
            part = "host" if spec.loop.process else "all"
        if part not in ("all", "loop", "host"):
            raise ValueError(f"unknown rig part {part!r}; known: all, loop, host, auto")
        self.part = part
        """Which devices this object built (:data:`RigPart`)."""
        if part != "all":
            in_loop = set(loop_device_names(spec))
            backends = {n: b for n, b in backends.items() if (n in in_loop) == (part == "loop")}
            if part == "host":
                emulators = {}  # the loop process starts them beside its devices
        self.path = path
        self.source = source
        self.text = source.text
        self.spec = spec
        self.clock: Clock = clock if clock is not None else make_clock(spec.clock)
        self.context = BackendContext(self.clock, "", spec.rate_hz, sections, {})
        self.emulators: dict[str, Any] = self.context.emulators
        self.devices: dict[str, Device] = {}
        self.warnings: list[str] = []
        """Configuration warnings (a bus above 70 % load), for the operator."""
        self.failed: dict[str, DeviceFault] = {}
        """With ``keep_going``: devices whose backend could not be created (a bus or
        host missing), in file order; the cause is the exception's ``__cause__``."""
        self._closed = False
        users = [cls for cls, *_ in (*backends.values(), *emulators.values())]
        needs_world = (spec.simulation is not None and part != "host") or any(
            isinstance(cls, WorldUser) and cls.uses_world for cls in users
        )
        self.world: Any = None
        if needs_world:
            world_cls = _world_class(spec, source)
            self.world = world_cls.from_context(grid_context(self.context))
            self.context.world = self.world
        try:
            for name, (cls, options, bus) in emulators.items():
                self._start_emulator(name, cls, options, bus)
            for name, (cls, options) in backends.items():
                try:
                    self.devices[name] = self._build(name, spec.devices[name], cls, options)
                except DeviceFault as exc:
                    if not keep_going:
                        raise
                    self.failed[name] = exc
            self._check_buses()
        except BaseException:
            self.shutdown()  # release what the backends built so far share
            raise

    def _start_emulator(self, name: str, cls: type, options: Any, bus: str | None) -> Any:
        try:
            emulator = cls(options, self.context.for_device(name), bus)
            # listed before start(): a failed start is still closed by shutdown()
            self.emulators[name] = emulator
            emulator.start()
        except (ValueError, TypeError, ValidationError) as exc:
            raise self.source.error(
                ("emulators", name), f"emulator rejected its options: {exc}"
            ) from exc
        except Exception as exc:  # noqa: BLE001 - reported with the emulator name
            raise DeviceFault(name, f"emulator could not be started: {exc}") from exc
        return emulator

    def _check_buses(self) -> None:
        """The bus-load budget: refuse above 90 %, warn above 70 % (worst-case bit stuffing)."""
        if not self.spec.buses:
            return
        for load in rig_bus_loads(self.context):
            try:
                message = check_load(load)
            except BusOverloadError as exc:
                raise self.source.error(("buses", load.bus), str(exc)) from exc
            if message is not None:
                self.warnings.append(message)

    @classmethod
    def load(
        cls,
        path: str | Path,
        clock: Clock | None = None,
        keep_going: bool = False,
        part: RigPart = "all",
    ) -> Rig:
        """Read, validate and build the rig file ``path``.

        Parameters
        ----------
        path : str or Path
        clock : Clock, optional
            Clock to use; default: the file's ``clock`` (a new clock).
        keep_going : bool
            Build every device that can be built and record the others in
            :attr:`failed` instead of raising (``hapticlab devices check``). A
            rig with failed devices is for reporting only: its apparatus is
            incomplete.
        part : {"all", "loop", "host", "auto"}
            Which devices to build (:data:`RigPart`): a rig with a loop
            process is built as ``host`` in the main process and ``loop`` in
            the loop process.

        Raises
        ------
        ConfigError
            The file is wrong (message ``FILE:LINE: field: problem``).
        DeviceFault
            A backend could not be created for another reason than its options.
        """
        return cls(load_yaml(path), clock, Path(path), keep_going, part)

    @classmethod
    def from_text(
        cls,
        text: str,
        file: str = "<rig>",
        clock: Clock | None = None,
        part: RigPart = "all",
    ) -> Rig:
        """Build a rig from YAML text (e.g. the copy stored in a session file)."""
        return cls(parse_yaml(text, file), clock, part=part)

    def _endpoint_options(self, name: str, entry: DeviceEntry, options: Any) -> Any:
        """``options`` with the address of the device's ``emulator`` (its ``endpoint()``)."""
        if entry.emulator is None:
            return options
        endpoint = getattr(self.emulators[entry.emulator], "endpoint", None)
        if not callable(endpoint):
            raise self.source.error(
                ("devices", name, "emulator"),
                f"emulator {entry.emulator!r} serves no network address (no endpoint())",
            )
        raw = {**entry.options, **endpoint()}
        return validate(type(options), raw, self.source, ("devices", name, "options"))

    def _build(self, name: str, entry: DeviceEntry, cls: type, options: Any) -> Device:
        options = self._endpoint_options(name, entry, options)
        try:
            backend = cls(options, self.context.for_device(name))
        except (ValueError, TypeError, ValidationError) as exc:
            raise self.source.error(
                ("devices", name), f"backend {entry.backend!r} rejected the device: {exc}"
            ) from exc
        except Exception as exc:  # noqa: BLE001 - reported with the device name
            raise DeviceFault(
                name, f"backend {entry.backend!r} could not be created: {exc}"
            ) from exc
        front_end = _FRONT_ENDS[entry.kind]
        if entry.kind == "stage" and entry.travel is not None:
            return ServoStage(name, backend, entry.backend, travel=entry.travel)
        return front_end(name, backend, entry.backend)

    # ------------------------------------------------------------------ access
    @property
    def name(self) -> str:
        """The rig's name (``rig:``)."""
        return self.spec.rig

    def device(self, name: str) -> Device:
        """The device ``name``; KeyError lists the known ones."""
        try:
            return self.devices[name]
        except KeyError:
            raise KeyError(
                f"no device {name!r} in rig {self.name!r}; known: {', '.join(self.devices)}"
            ) from None

    @property
    def stages(self) -> tuple[ServoStage, ServoStage]:
        """The x1 and x2 stages of the apparatus, in that order."""
        a, b = (self.devices[n] for n in self.spec.apparatus.stages)
        return a, b  # type: ignore[return-value]

    @property
    def force_sensor(self) -> ForceSensor:
        """The force/torque sensor under the handle."""
        return self.devices[self.spec.apparatus.force_sensor]  # type: ignore[return-value]

    @property
    def motion_capture(self) -> MotionCapture | None:
        """The motion-capture system, None when the apparatus has none."""
        name = self.spec.apparatus.motion_capture
        return None if name is None else self.devices[name]  # type: ignore[return-value]

    @property
    def simulated_participant(self) -> Any:
        """The simulated participant behind the devices, None on a real rig.

        The world's participant (``rig.world.participant``), or, when the world
        is in an emulator process (``kind: process``), that emulator's link to
        it (same methods: ``reach``, ``hold``, ``follow``, ``truth``).
        """
        if self.world is not None:
            return getattr(self.world, "participant", None)
        for emulator in self.emulators.values():
            participant = getattr(emulator, "participant", None)
            if participant is not None:
                return participant
        return None

    @property
    def display(self) -> ParticipantScreen | None:
        """The participant's screen (the device of kind ``display``), None when there is none."""
        for device in self.devices.values():
            if isinstance(device, ParticipantScreen):
                return device
        return None

    # ------------------------------------------------------------------ lifecycle
    def bring_up(self) -> None:
        """Configure and activate every device in file order.

        On a failure the devices already touched (including the failing one)
        are shut down in reverse order and the error is raised again.
        """
        touched: list[Device] = []
        for device in self.devices.values():
            touched.append(device)
            try:
                device.bring_up()
            except BaseException:
                for done in reversed(touched):
                    done.shutdown()
                raise

    def bring_down(self) -> None:
        """Deactivate and clean up every device in reverse order, best effort.

        Every device is tried; the first error is raised afterwards.
        """
        first: DeviceError | None = None
        for device in reversed(self.devices.values()):
            try:
                device.bring_down()
            except DeviceError as exc:
                first = first or exc
        if first is not None:
            raise first

    def shutdown(self) -> None:
        """Finalize every device (reverse order), then close shared resources and
        the emulators. Never raises.

        A shared resource (``context.shared``) is closed, once, when it has a
        ``close()`` method; it stays in ``context.shared`` for inspection. The
        emulators are closed after the resources, in reverse order, and stay
        in :attr:`emulators`.
        """
        for device in reversed(self.devices.values()):
            device.shutdown()
        if self._closed:
            return
        self._closed = True
        resources = [*self.emulators.values(), *self.context.shared.values()]
        for resource in reversed(resources):
            close = getattr(resource, "close", None)
            if callable(close):
                try:
                    close()
                except Exception:  # noqa: BLE001, S110 - shutdown must go on
                    pass

    def __enter__(self) -> Rig:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.shutdown()

    def __repr__(self) -> str:
        where = self.path if self.path is not None else self.source.file
        return f"Rig({self.name!r}, {where}, devices: {', '.join(self.devices)})"


__all__ = [
    "DEFAULT_RIG",
    "ConfigError",
    "DeviceEntry",
    "EmulatorEntry",
    "Rig",
    "RigFile",
    "default_rig_path",
    "parse_rig",
]
