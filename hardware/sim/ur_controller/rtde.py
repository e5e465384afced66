"""The RTDE wire protocol (port 30004), server side: messages, variable types, recipes.

Every message is ``uint16 size`` (header included) + ``uint8 type`` + payload, big-endian.
A client asks for protocol version 2 ('V'), the controller version ('v'), sets up output
recipes ('O': frequency + names; the reply gives each name's type) and input recipes ('I':
names; the reply gives the recipe id and types), starts ('S') or pauses ('P') the stream, and
then the controller sends output data packages ('U') while the client sends input packages
('U', recipe id first) that write the controller's input registers.

ur-rtde decodes data packages with its own name -> type table (it ignores the types in the
reply), so the types below must be the ones UR documents; a name this table does not know is
answered "NOT_FOUND", which makes the client refuse the recipe with a message naming it.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any, Mapping

REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
CONTROL_PACKAGE_SETUP_OUTPUTS = ord("O")
CONTROL_PACKAGE_SETUP_INPUTS = ord("I")
CONTROL_PACKAGE_START = ord("S")
CONTROL_PACKAGE_PAUSE = ord("P")

PROTOCOL_VERSION = 2
HEADER = struct.Struct(">HB")
NOT_FOUND = "NOT_FOUND"

# struct codes and the number of values of each RTDE type.
TYPE_FORMATS: dict[str, tuple[str, int]] = {
    "BOOL": ("?", 1),
    "UINT8": ("B", 1),
    "UINT32": ("I", 1),
    "UINT64": ("Q", 1),
    "INT32": ("i", 1),
    "DOUBLE": ("d", 1),
    "VECTOR3D": ("3d", 3),
    "VECTOR6D": ("6d", 6),
    "VECTOR6INT32": ("6i", 6),
    "VECTOR6UINT32": ("6I", 6),
}

_V6D = "VECTOR6D"
OUTPUT_TYPES: dict[str, str] = {
    "timestamp": "DOUBLE",
    "target_q": _V6D, "target_qd": _V6D, "target_qdd": _V6D, "target_current": _V6D, "target_moment": _V6D,
    "actual_q": _V6D, "actual_qd": _V6D, "actual_qdd": _V6D, "actual_current": _V6D,
    "actual_current_as_torque": _V6D, "actual_moment": _V6D, "joint_control_output": _V6D,
    "actual_TCP_pose": _V6D, "actual_TCP_speed": _V6D, "actual_TCP_force": _V6D,
    "target_TCP_pose": _V6D, "target_TCP_speed": _V6D,
    "actual_digital_input_bits": "UINT64", "actual_digital_output_bits": "UINT64",
    "joint_temperatures": _V6D, "actual_execution_time": "DOUBLE",
    "robot_mode": "INT32", "joint_mode": "VECTOR6INT32", "safety_mode": "INT32", "safety_status": "INT32",
    "actual_tool_accelerometer": "VECTOR3D", "speed_scaling": "DOUBLE", "target_speed_fraction": "DOUBLE",
    "actual_momentum": "DOUBLE", "actual_main_voltage": "DOUBLE", "actual_robot_voltage": "DOUBLE",
    "actual_robot_current": "DOUBLE", "actual_joint_voltage": _V6D,
    "runtime_state": "UINT32", "robot_status_bits": "UINT32", "safety_status_bits": "UINT32",
    "elbow_position": "VECTOR3D", "elbow_velocity": "VECTOR3D",
    "standard_analog_input0": "DOUBLE", "standard_analog_input1": "DOUBLE",
    "standard_analog_output0": "DOUBLE", "standard_analog_output1": "DOUBLE",
    "analog_io_types": "UINT32", "io_current": "DOUBLE",
    "tool_mode": "UINT32", "tool_analog_input_types": "UINT32", "tool_analog_input0": "DOUBLE",
    "tool_analog_input1": "DOUBLE", "tool_output_voltage": "INT32", "tool_output_current": "DOUBLE",
    "tool_temperature": "DOUBLE", "tcp_force_scalar": "DOUBLE",
    "ft_raw_wrench": _V6D, "payload": "DOUBLE", "payload_cog": "VECTOR3D", "payload_inertia": _V6D,
    "script_control_line": "UINT32",
    "output_bit_registers0_to_31": "UINT32", "output_bit_registers32_to_63": "UINT32",
    "input_bit_registers0_to_31": "UINT32", "input_bit_registers32_to_63": "UINT32",
}
for _i in range(48):
    OUTPUT_TYPES[f"output_int_register_{_i}"] = "INT32"
    OUTPUT_TYPES[f"output_double_register_{_i}"] = "DOUBLE"
    OUTPUT_TYPES[f"input_int_register_{_i}"] = "INT32"
    OUTPUT_TYPES[f"input_double_register_{_i}"] = "DOUBLE"
for _i in range(64, 128):
    OUTPUT_TYPES[f"output_bit_register_{_i}"] = "BOOL"
    OUTPUT_TYPES[f"input_bit_register_{_i}"] = "BOOL"

INPUT_TYPES: dict[str, str] = {
    "speed_slider_mask": "UINT32", "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8", "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8", "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8", "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8", "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE", "standard_analog_output_1": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32", "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": _V6D,
}
for _i in range(48):
    INPUT_TYPES[f"input_int_register_{_i}"] = "INT32"
    INPUT_TYPES[f"input_double_register_{_i}"] = "DOUBLE"
for _i in range(64, 128):
    INPUT_TYPES[f"input_bit_register_{_i}"] = "BOOL"


def zero(rtde_type: str) -> Any:
    fmt, n = TYPE_FORMATS[rtde_type]
    value: Any = False if fmt == "?" else (0.0 if fmt[-1] == "d" else 0)
    return value if n == 1 else (value,) * n


def encode(msg_type: int, payload: bytes = b"") -> bytes:
    return HEADER.pack(HEADER.size + len(payload), msg_type) + payload


def split_names(payload: bytes) -> list[str]:
    """Variable names of a setup message (ur-rtde ends the list with a comma)."""
    return [n.strip() for n in payload.decode("ascii", "replace").split(",") if n.strip()]


@dataclass(frozen=True)
class Recipe:
    """One output or input recipe of a session: names, their types and the packing."""

    recipe_id: int
    names: tuple[str, ...]
    types: tuple[str, ...]
    frequency: float = 0.0  # outputs only: packages per second the client asked for

    @property
    def valid(self) -> bool:
        return NOT_FOUND not in self.types

    @property
    def struct(self) -> struct.Struct:
        return struct.Struct(">B" + "".join(TYPE_FORMATS[t][0] for t in self.types))

    def reply(self) -> bytes:
        return bytes([self.recipe_id]) + ",".join(self.types).encode("ascii")


class OutputPacker:
    """Packs one output recipe's data package from a name -> value mapping (missing names
    are sent as zeros of their type)."""

    def __init__(self, recipe: Recipe):
        self.recipe = recipe
        self._struct = recipe.struct
        self._vector = [TYPE_FORMATS[t][1] > 1 for t in recipe.types]
        self._zeros = [zero(t) for t in recipe.types]

    def pack(self, values: Mapping[str, Any]) -> bytes:
        flat: list[Any] = [self.recipe.recipe_id]
        for name, is_vec, z in zip(self.recipe.names, self._vector, self._zeros):
            v = values.get(name, z)
            if is_vec:
                flat.extend(v)
            else:
                flat.append(v)
        return encode(DATA_PACKAGE, self._struct.pack(*flat))


def output_recipe(recipe_id: int, payload: bytes) -> Recipe:
    """An 'O' request (double frequency + names) as a recipe."""
    (frequency,) = struct.unpack(">d", payload[:8])
    names = tuple(split_names(payload[8:]))
    return Recipe(recipe_id, names, tuple(OUTPUT_TYPES.get(n, NOT_FOUND) for n in names), frequency)


def input_recipe(recipe_id: int, payload: bytes) -> Recipe:
    names = tuple(split_names(payload))
    return Recipe(recipe_id, names, tuple(INPUT_TYPES.get(n, NOT_FOUND) for n in names))


def unpack_inputs(recipe: Recipe, body: bytes) -> dict[str, Any]:
    """The register values of an input data package (body after the recipe id byte).

    A package shorter than its recipe (a client that packs fewer values than it set up)
    yields the leading fields that are complete, rather than nothing."""
    out: dict[str, Any] = {}
    offset = 0
    for name, t in zip(recipe.names, recipe.types):
        fmt, n = TYPE_FORMATS[t]
        size = struct.calcsize(">" + fmt)
        if offset + size > len(body):
            break
        vals = struct.unpack_from(">" + fmt, body, offset)
        out[name] = vals[0] if n == 1 else vals
        offset += size
    return out


def version_reply(version: tuple[int, int, int, int]) -> bytes:
    return encode(GET_URCONTROL_VERSION, struct.pack(">IIII", *version))


class RtdeSession:
    """One client's RTDE conversation, without the socket: ``handle`` answers a request (or
    takes an input package), ``data`` packs the next output package once the client started."""

    def __init__(self, version: tuple[int, int, int, int], write_inputs):
        self.version = version
        self._write_inputs = write_inputs  # called with {register: value} of each input package
        self.protocol = 0
        self.outputs: Recipe | None = None
        self._packer: OutputPacker | None = None
        self.inputs: dict[int, Recipe] = {}
        self.started = False
        self.packages_in = 0

    def handle(self, msg_type: int, payload: bytes) -> bytes | None:
        if msg_type == REQUEST_PROTOCOL_VERSION:
            (asked,) = struct.unpack(">H", payload[:2]) if len(payload) >= 2 else (0,)
            accepted = asked in (1, PROTOCOL_VERSION)
            if accepted:
                self.protocol = asked
            return encode(REQUEST_PROTOCOL_VERSION, bytes([1 if accepted else 0]))
        if msg_type == GET_URCONTROL_VERSION:
            return version_reply(self.version)
        if msg_type == CONTROL_PACKAGE_SETUP_OUTPUTS:
            recipe = output_recipe(1, payload)
            if recipe.valid:
                self.outputs, self._packer = recipe, OutputPacker(recipe)
            return encode(CONTROL_PACKAGE_SETUP_OUTPUTS, recipe.reply())
        if msg_type == CONTROL_PACKAGE_SETUP_INPUTS:
            recipe = input_recipe(len(self.inputs) + 1, payload)
            if recipe.valid:
                self.inputs[recipe.recipe_id] = recipe
            else:
                recipe = Recipe(0, recipe.names, recipe.types)
            return encode(CONTROL_PACKAGE_SETUP_INPUTS, recipe.reply())
        if msg_type == CONTROL_PACKAGE_START:
            self.started = self.outputs is not None or bool(self.inputs)
            return encode(CONTROL_PACKAGE_START, bytes([1 if self.started else 0]))
        if msg_type == CONTROL_PACKAGE_PAUSE:
            self.started = False
            return encode(CONTROL_PACKAGE_PAUSE, bytes([1]))
        if msg_type == DATA_PACKAGE and payload:
            recipe = self.inputs.get(payload[0])
            if recipe is not None:
                self.packages_in += 1
                self._write_inputs(unpack_inputs(recipe, payload[1:]))
            return None
        return None  # text messages and unknown types need no answer

    def data(self, values: Mapping[str, Any]) -> bytes | None:
        if not self.started or self._packer is None:
            return None
        return self._packer.pack(values)

    @property
    def frequency(self) -> float:
        return self.outputs.frequency if self.outputs is not None else 0.0
