"""The hand stack's iceoryx2 topics for Python readers.

The stack's processes exchange `#[repr(C)]` samples (crates/hand-bus/src/
samples.rs) through iceoryx2 publish-subscribe services named
``<instance>/<process>/<topic>``. This module mirrors those layouts as
``ctypes.Structure`` classes, each with the iceoryx2 type name the Rust side
registers, so that iceoryx2's official Python bindings (0.10) can open the
services and read the samples in place:

    import iceoryx2 as iox2
    import hand_bus

    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    states = hand_bus.subscribe(node, "hand", hand_bus.PLANT_STATE)
    for state in hand_bus.samples(states):      # copies, never blocks
        print(state.seq, state.theta_o)

The layouts are checked against the Rust types by the test suite
(tests/python.rs): a sample published by Rust with every field distinct is
read back here field by field. When the Rust layout changes, LAYOUT_VERSION
and the type names move with it and iceoryx2 refuses a reader built from the
old layout (``IncompatibleTypes``: update this module). A reader may hold up
to ``MAX_BORROWED_SAMPLES`` samples at once; ``samples()`` copies each one
out and releases it, so it never runs into that limit.
"""

import ctypes
from dataclasses import dataclass
from typing import Iterator, Type

import iceoryx2 as iox2

#: The version of every layout below; part of each iceoryx2 type name.
LAYOUT_VERSION = 3

#: A `u64` time or duration that holds no measurement.
NOT_MEASURED = 2**64 - 1

#: Samples one subscriber may hold at once (the services' limit).
MAX_BORROWED_SAMPLES = 2

_u64 = ctypes.c_uint64
_u32 = ctypes.c_uint32
_f64 = ctypes.c_double


def _named(rust_name: str):
    """Gives a structure the iceoryx2 type name of its Rust twin."""

    def decorate(cls):
        cls.type_name = staticmethod(lambda: f"hand_bus::{rust_name}@v{LAYOUT_VERSION}")
        return cls

    return decorate


class _Sample(ctypes.Structure):
    def to_dict(self) -> dict:
        """The fields by name (arrays as lists, nested samples as dicts)."""
        out = {}
        for name, kind in self._fields_:
            value = getattr(self, name)
            if isinstance(value, _Sample):
                value = value.to_dict()
            elif isinstance(value, ctypes.Array):
                value = [v.to_dict() if isinstance(v, _Sample) else v for v in value]
            out[name] = value
        return out


@_named("PlantState")
class PlantState(_Sample):
    """The hand and the object after a physics step (`<instance>/plant/state`)."""

    _fields_ = [
        ("seq", _u64),
        ("t_sample_ns", _u64),
        ("sim_time_ns", _u64),
        ("applied_command_seq", _u64),
        ("watchdog_trips", _u64),
        ("refused_commands", _u64),
        ("clamped_commands", _u64),
        ("held_theta11_desired", _f64),
        ("held_theta21_desired", _f64),
        ("held_integral", _f64),
        ("x_o", _f64),
        ("y_o", _f64),
        ("theta_o", _f64),
        ("dx_o", _f64),
        ("dy_o", _f64),
        ("dtheta_o", _f64),
        ("theta11", _f64),
        ("theta12", _f64),
        ("theta13", _f64),
        ("theta21", _f64),
        ("theta22", _f64),
        ("dtheta11", _f64),
        ("dtheta12", _f64),
        ("dtheta13", _f64),
        ("dtheta21", _f64),
        ("dtheta22", _f64),
        ("d_n", _f64 * 2),
        ("d_t", _f64 * 2),
        ("flags", _u32),
        ("reserved", _u32),
    ]

    WATCHDOG_SAFE_OUTPUT = 1 << 0
    COMMAND_REFUSED = 1 << 1
    GRASP_LOST = 1 << 2
    STOPPING = 1 << 3
    HOLDING = 1 << 4
    COMMAND_CLAMPED = 1 << 5


@_named("VisionEstimate")
class VisionEstimate(_Sample):
    """The camera's orientation estimate (`<instance>/vision/estimate`)."""

    _fields_ = [
        ("seq", _u64),
        ("answers_state_seq", _u64),
        ("frame_seq", _u64),
        ("capture_time_ns", _u64),
        ("delivery_time_ns", _u64),
        ("theta_o_measured", _f64),
        ("delay_ms", _f64),
        ("fresh_bound_ns", _u64),
        ("valid", _u32),
        ("withheld", _u32),
    ]


@_named("TorqueCommand")
class TorqueCommand(_Sample):
    """The controller's torques for one state (`<instance>/controller/command`)."""

    _fields_ = [
        ("seq", _u64),
        ("answers_state_seq", _u64),
        ("estimate_seq", _u64),
        ("t_computed_ns", _u64),
        ("estimate_age_ns", _u64),
        ("u11", _f64),
        ("u12", _f64),
        ("u13", _f64),
        ("u21", _f64),
        ("u22", _f64),
        ("theta11_desired", _f64),
        ("theta21_desired", _f64),
        ("theta_o_desired", _f64),
        ("kp_index", _f64),
        ("kp_thumb", _f64),
        ("kd", _f64),
        ("integral", _f64),
        ("estimate_theta_o", _f64),
        ("vision_delay_ms", _f64),
    ]


@_named("PlantRecord")
class PlantRecord(_Sample):
    """What the plant did in one sample (`<instance>/plant/record`)."""

    _fields_ = [
        ("state", PlantState),
        ("command", TorqueCommand),
        ("torques", _f64 * 5),
        ("source", _u32),
        ("reserved", _u32),
    ]

    FRESH = 0
    HELD = 1
    INITIAL = 2


@_named("CycleTelemetry")
class CycleTelemetry(_Sample):
    """One cycle of a process (`<instance>/<process>/telemetry`)."""

    _fields_ = [
        ("cycle", _u64),
        ("deadline_ns", _u64),
        ("wake_ns", _u64),
        ("work_end_ns", _u64),
        ("overruns", _u64),
        ("skipped_cycles", _u64),
        ("compute_ns", _u64),
        ("latency_ns", _u64),
        ("estimate_age_ns", _u64),
        ("process", _u32),
        ("reserved", _u32),
    ]


@_named("ControlRequest")
class ControlRequest(_Sample):
    """A live change of the camera timing (`<instance>/supervisor/control`)."""

    _fields_ = [
        ("seq", _u64),
        ("delay_ms", _f64),
        ("jitter_ms", _f64),
        ("drop_probability", _f64),
    ]


@_named("ControlReply")
class ControlReply(_Sample):
    """Vision's answer to a control request (`<instance>/vision/control_reply`)."""

    _fields_ = [
        ("answers_seq", _u64),
        ("delay_ms", _f64),
        ("jitter_ms", _f64),
        ("drop_probability", _f64),
        ("max_delay_ms", _f64),
        ("predicted_critical_delay_ms", _f64),
        ("accepted", _u32),
        ("error_code", _u32),
    ]


@_named("ProcessAggregate")
class ProcessAggregate(_Sample):
    """One process in the supervisor's aggregates."""

    _fields_ = [
        ("state", _u32),
        ("fifo_granted", _u32),
        ("cycles", _u64),
        ("deadline_misses", _u64),
        ("sequence_gaps", _u64),
        ("restarts", _u64),
        ("watchdog_trips", _u64),
        ("hold_episodes", _u64),
        ("silences", _u64),
    ]


@_named("HistogramAggregate")
class HistogramAggregate(_Sample):
    """One latency histogram in the supervisor's aggregates (ns)."""

    _fields_ = [
        ("count", _u64),
        ("p50_ns", _u64),
        ("p99_ns", _u64),
        ("max_ns", _u64),
        ("last_second", _u64),
        ("last_count", _u64),
        ("last_p50_ns", _u64),
        ("last_p99_ns", _u64),
        ("last_max_ns", _u64),
    ]


@_named("StackAggregates")
class StackAggregates(_Sample):
    """The supervisor's figures of the run, once a second
    (`<instance>/supervisor/aggregates`, what `supervisor top` shows)."""

    _fields_ = [
        ("seq", _u64),
        ("run_time_ns", _u64),
        ("duration_ns", _u64),
        ("rows_written", _u64),
        ("processes", ProcessAggregate * 3),
        ("histograms", HistogramAggregate * 8),
        ("vision_delay_ms", _f64),
        ("estimate_age_ms", _f64),
        ("loop_gain_per_s", _f64),
        ("predicted_critical_delay_ms", _f64),
        ("phase", _u32),
        ("mode", _u32),
        ("controller", _u32),
        ("reserved", _u32),
    ]


@dataclass(frozen=True)
class Topic:
    """A topic of every instance: `<instance>/<process>/<name>` of `sample`."""

    process: str
    name: str
    sample: Type[_Sample]

    def service_name(self, instance: str) -> str:
        return f"{instance}/{self.process}/{self.name}"


PLANT_STATE = Topic("plant", "state", PlantState)
PLANT_GROUND_TRUTH = Topic("plant", "ground_truth", PlantState)
PLANT_RECORD = Topic("plant", "record", PlantRecord)
VISION_ESTIMATE = Topic("vision", "estimate", VisionEstimate)
CONTROLLER_COMMAND = Topic("controller", "command", TorqueCommand)
PLANT_TELEMETRY = Topic("plant", "telemetry", CycleTelemetry)
VISION_TELEMETRY = Topic("vision", "telemetry", CycleTelemetry)
CONTROLLER_TELEMETRY = Topic("controller", "telemetry", CycleTelemetry)
SUPERVISOR_CONTROL = Topic("supervisor", "control", ControlRequest)
VISION_CONTROL_REPLY = Topic("vision", "control_reply", ControlReply)
SUPERVISOR_AGGREGATES = Topic("supervisor", "aggregates", StackAggregates)

#: Every topic a reader can open, by `<process>/<name>`.
TOPICS = {
    f"{t.process}/{t.name}": t
    for t in (
        PLANT_STATE,
        PLANT_GROUND_TRUTH,
        PLANT_RECORD,
        VISION_ESTIMATE,
        CONTROLLER_COMMAND,
        PLANT_TELEMETRY,
        VISION_TELEMETRY,
        CONTROLLER_TELEMETRY,
        SUPERVISOR_CONTROL,
        VISION_CONTROL_REPLY,
        SUPERVISOR_AGGREGATES,
    )
}


class StackNotRunning(RuntimeError):
    """No stack of that instance publishes the topic."""


def subscribe(node, instance: str, topic: Topic, buffer_size: int = 64):
    """A subscriber on `topic` of the running stack `instance`, holding up
    to `buffer_size` samples (or the topic's limit, if smaller).

    Opens the existing service (it never creates one: a reader must not
    leave services behind). Raises `StackNotRunning` when the instance has
    no such service, and says what a type mismatch means.
    """
    name = iox2.ServiceName.new(topic.service_name(instance))
    try:
        service = node.service_builder(name).publish_subscribe(topic.sample).open()
    except iox2.PublishSubscribeOpenError as e:
        text = str(e)
        if "DoesNotExist" in text:
            raise StackNotRunning(
                f"no stack '{instance}' publishes {topic.service_name(instance)}: "
                "start one (supervisor run --instance NAME) or check the instance name"
            ) from e
        if "IncompatibleTypes" in text:
            raise RuntimeError(
                f"{topic.service_name(instance)} carries another layout than "
                f"{topic.sample.type_name()}: the stack was built from another version of "
                "crates/hand-bus/src/samples.rs; use the hand_bus.py of that version"
            ) from e
        raise
    # Each topic has its own largest buffer (the aggregates keep 2): ask
    # for no more than the service allows.
    allowed = service.static_config.subscriber_max_buffer_size
    return service.subscriber_builder().buffer_size(min(buffer_size, allowed)).create()


def samples(subscriber) -> Iterator[_Sample]:
    """Every sample waiting for `subscriber`, each copied out of shared
    memory and released at once; stops when none is waiting."""
    while True:
        sample = subscriber.receive()
        if sample is None:
            return
        value = type(sample.payload().contents).from_buffer_copy(sample.payload().contents)
        sample.delete()
        yield value
