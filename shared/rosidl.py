"""ROS 2 interface definitions (.msg, .srv, .action) and their RIHS01 type hashes, as rosidl makes them.

A ROS 2 node puts the type hash of every topic, service and action into its keys and graph tokens
(REP-2011); a peer whose hash differs is a different type. The hash is sha256 over a canonical JSON
of the type's description: its fields (name, type id, capacities, nested type name) and the
descriptions of every type it refers to, sorted by name, without default values or constants
(ros2/rosidl, rosidl_generator_type_description: `calculate_type_hash`). A service is described as
its request, response and event messages; an action as its goal, result and feedback, its two
services and its feedback message (rosidl_parser.definition: Service, Action).

Definitions are looked up in search roots laid out as `<root>/<pkg>/<Name>.msg` (shared/msgs) or
as a ROS share folder, `<root>/<pkg>/msg/<Name>.msg`, `.../srv/<Name>.srv`, `.../action/<Name>.action`.
Pure: reads the definition files, nothing else.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

MSG_ROOT = Path(__file__).parent / "msgs"

# type_description_interfaces/msg/FieldType.msg
NESTED_TYPE = 1
_TYPE_IDS = {"int8": 2, "uint8": 3, "int16": 4, "uint16": 5, "int32": 6, "uint32": 7, "int64": 8,
             "uint64": 9, "float32": 10, "float64": 11, "char": 3, "bool": 15, "byte": 16,
             "string": 17, "wstring": 18}   # .msg char is uint8 in IDL, byte is octet
_BOUNDED_STRING = {"string": 21, "wstring": 22}
_ARRAY, _BOUNDED_SEQUENCE, _UNBOUNDED_SEQUENCE = 48, 96, 144   # added to the element's type id
PRIMITIVES = frozenset(_TYPE_IDS) - {"string", "wstring"}
HASH_PREFIX = "RIHS01_"


class InterfaceError(ValueError):
    """An interface definition that cannot be found or parsed."""


@dataclass(frozen=True)
class Field:
    name: str
    base: str                  # primitive, "string", "wstring" or a message type "pkg/msg/T"
    array: str = ""            # "" | "fixed" | "bounded" | "unbounded"
    capacity: int = 0          # array size or sequence bound
    string_capacity: int = 0   # bound of string<=N

    @property
    def is_sequence(self) -> bool:
        return self.array in ("bounded", "unbounded")

    def type_id(self) -> int:
        if self.base in _TYPE_IDS:
            tid = _BOUNDED_STRING[self.base] if self.string_capacity else _TYPE_IDS[self.base]
        else:
            tid = NESTED_TYPE
        offsets = {"": 0, "fixed": _ARRAY, "bounded": _BOUNDED_SEQUENCE, "unbounded": _UNBOUNDED_SEQUENCE}
        return tid + offsets[self.array]

    def line(self) -> str:
        """The field as a .msg line, nested types as `pkg/Type` (what ros2msg parsers accept)."""
        typ = self.base if self.base in _TYPE_IDS else "{0}/{2}".format(*self.base.split("/"))
        if self.string_capacity:
            typ += f"<={self.string_capacity}"
        suffixes = {"": "", "fixed": f"[{self.capacity}]", "bounded": f"[<={self.capacity}]", "unbounded": "[]"}
        suffix = suffixes[self.array]
        return f"{typ}{suffix} {self.name}"

    def description(self) -> dict[str, Any]:
        nested = "" if self.base in _TYPE_IDS else self.base
        return {"name": self.name, "type": {"type_id": self.type_id(), "capacity": self.capacity,
                                            "string_capacity": self.string_capacity, "nested_type_name": nested}}


@dataclass(frozen=True)
class Constant:
    name: str
    type: str
    value: str


@dataclass(frozen=True)
class Struct:
    """One message: a .msg file, or one part of a .srv or .action."""
    name: str                  # "pkg/msg/T", "pkg/srv/S_Request", "pkg/action/A_Goal", ...
    fields: tuple[Field, ...]
    constants: tuple[Constant, ...] = ()


_LINE = re.compile(r"(?P<type>[A-Za-z_][\w/]*(?:<=\d+)?)(?P<array>\[(?:<=)?\d*\])?\s+(?P<name>\w+)"
                   r"(?:\s*(?P<eq>=)\s*(?P<const>.+)|\s+(?P<default>.+))?")


def _strip_comment(line: str) -> str:
    quote = ""
    for i, ch in enumerate(line):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            return line[:i].strip()
    return line.strip()


def parse_struct(text: str, name: str) -> Struct:
    """A message's fields and constants. Relative type names resolve in the package of `name`."""
    package = name.split("/")[0]
    fields: list[Field] = []
    constants: list[Constant] = []
    for raw in text.splitlines():
        line = _strip_comment(raw)
        if not line:
            continue
        m = _LINE.fullmatch(line)
        if not m:
            raise InterfaceError(f"{name}: cannot parse the line {raw.strip()!r}")
        typ, array = m["type"], m["array"]
        string_capacity = 0
        if "<=" in typ:
            typ, bound = typ.split("<=")
            if typ not in _BOUNDED_STRING:
                raise InterfaceError(f"{name}: only strings take a bound, not {typ!r} in {raw.strip()!r}")
            string_capacity = int(bound)
        if typ not in _TYPE_IDS:
            parts = typ.split("/")
            if len(parts) == 1:
                parts = [package, parts[0]]
            if len(parts) == 2:
                parts = [parts[0], "msg", parts[1]]
            typ = "/".join(parts)
        if m["eq"]:
            if array or typ not in _TYPE_IDS:
                raise InterfaceError(f"{name}: constant {m['name']} must be of a primitive or string type")
            constants.append(Constant(m["name"], typ, m["const"].strip()))
            continue
        kind, capacity = "", 0
        if array:
            inner = array[1:-1]
            if not inner:
                kind = "unbounded"
            elif inner.startswith("<="):
                kind, capacity = "bounded", int(inner[2:])
            else:
                kind, capacity = "fixed", int(inner)
        fields.append(Field(m["name"], typ, kind, capacity, string_capacity))
    if not fields:   # rosidl gives an empty structure one placeholder member
        fields.append(Field("structure_needs_at_least_one_member", "uint8"))
    return Struct(name, tuple(fields), tuple(constants))


def _sections(text: str, count: int, name: str) -> list[str]:
    parts = re.split(r"^---[ \t]*$", text, flags=re.MULTILINE)
    if len(parts) != count:
        raise InterfaceError(f"{name}: expected {count} sections separated by '---', found {len(parts)}")
    return parts


@dataclass(frozen=True)
class Interface:
    """A message, service or action: its top-level description and every struct it defines."""
    name: str                         # "pkg/msg/T" | "pkg/srv/S" | "pkg/action/A"
    top: Struct                       # for a service or action, the struct of its parts
    defined: tuple[Struct, ...]       # the structs this definition makes (besides `top`)


def _service(name: str, request: Struct, response: Struct) -> Interface:
    event = Struct(f"{name}_Event", (Field("info", "service_msgs/msg/ServiceEventInfo"),
                                     Field("request", request.name, "bounded", 1),
                                     Field("response", response.name, "bounded", 1)))
    top = Struct(name, (Field("request_message", request.name), Field("response_message", response.name),
                        Field("event_message", event.name)))
    return Interface(name, top, (request, response, event))


def parse_interface(text: str, name: str) -> Interface:
    """An interface from its definition text; `name` is "pkg/msg/T", "pkg/srv/S" or "pkg/action/A"."""
    _, kind, _ = _split(name)
    if kind == "msg":
        s = parse_struct(text, name)
        return Interface(name, s, ())
    if kind == "srv":
        req, resp = _sections(text, 2, name)
        return _service(name, parse_struct(req, f"{name}_Request"), parse_struct(resp, f"{name}_Response"))
    goal_t, result_t, feedback_t = _sections(text, 3, name)
    goal = parse_struct(goal_t, f"{name}_Goal")
    result = parse_struct(result_t, f"{name}_Result")
    feedback = parse_struct(feedback_t, f"{name}_Feedback")
    uuid = Field("goal_id", "unique_identifier_msgs/msg/UUID")
    send_goal = _service(f"{name}_SendGoal",
                         Struct(f"{name}_SendGoal_Request", (uuid, Field("goal", goal.name))),
                         Struct(f"{name}_SendGoal_Response", (Field("accepted", "bool"),
                                                              Field("stamp", "builtin_interfaces/msg/Time"))))
    get_result = _service(f"{name}_GetResult",
                          Struct(f"{name}_GetResult_Request", (uuid,)),
                          Struct(f"{name}_GetResult_Response", (Field("status", "int8"), Field("result", result.name))))
    feedback_message = Struct(f"{name}_FeedbackMessage", (uuid, Field("feedback", feedback.name)))
    top = Struct(name, (Field("goal", goal.name), Field("result", result.name), Field("feedback", feedback.name),
                        Field("send_goal_service", send_goal.name), Field("get_result_service", get_result.name),
                        Field("feedback_message", feedback_message.name)))
    return Interface(name, top, (goal, result, feedback, send_goal.top, *send_goal.defined, get_result.top,
                                 *get_result.defined, feedback_message))


def _split(name: str) -> tuple[str, str, str]:
    parts = name.split("/")
    if len(parts) != 3 or parts[1] not in ("msg", "srv", "action") or not all(parts):
        raise InterfaceError(f"{name!r} is not a full interface name such as 'sensor_msgs/msg/JointState'")
    return parts[0], parts[1], parts[2]


def full_name(msgtype: str) -> str:
    """`sensor_msgs/JointState` -> `sensor_msgs/msg/JointState`; full names pass unchanged."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else msgtype


class Library:
    """Interface definitions found in search roots (first root wins), parsed once, and their hashes."""

    def __init__(self, roots: Iterable[Path] = (MSG_ROOT,)):
        self.roots = tuple(Path(r) for r in roots)
        # parsed once per library; a cache on the methods would keep every library alive
        self._interfaces: dict[str, Interface] = {}
        self._structs: dict[str, Struct] = {}
        self._hashes: dict[str, str] = {}

    def path(self, name: str) -> Path:
        pkg, kind, base = _split(name)
        for root in self.roots:
            for p in (root / pkg / kind / f"{base}.{kind}", root / pkg / f"{base}.{kind}"):
                if p.is_file():
                    return p
        raise InterfaceError(f"no definition of {name} in {', '.join(str(r) for r in self.roots)}")

    def interface(self, name: str) -> Interface:
        got = self._interfaces.get(name)
        if got is None:
            got = self._interfaces[name] = parse_interface(self.path(name).read_text(), name)
        return got

    def struct(self, name: str) -> Struct:
        """The struct of any type: a message, a service or action (its parts as fields), or one of
        the structs a service or action defines (`pkg/srv/S_Request`, `pkg/action/A_SendGoal`, ...)."""
        got = self._structs.get(name)
        if got is None:
            got = self._structs[name] = self._find_struct(name)
        return got

    def _find_struct(self, name: str) -> Struct:
        pkg, kind, base = _split(name)
        if kind == "msg":
            return self.interface(name).top
        owner = base
        while owner:
            try:
                iface = self.interface(f"{pkg}/{kind}/{owner}")
            except InterfaceError:
                owner = owner.rpartition("_")[0]
                continue
            for s in (iface.top, *iface.defined):
                if s.name == name:
                    return s
            break
        raise InterfaceError(f"no definition of {name} in {', '.join(str(r) for r in self.roots)}")

    def description(self, name: str) -> dict[str, Any]:
        """rosidl's type description: {type_description, referenced_type_descriptions} (sorted)."""
        top = self.struct(name)
        seen: dict[str, Struct] = {}
        todo = [f.base for f in top.fields if f.base not in _TYPE_IDS]
        while todo:
            n = todo.pop()
            if n in seen:
                continue
            seen[n] = s = self.struct(n)
            todo.extend(f.base for f in s.fields if f.base not in _TYPE_IDS)

        def desc(s: Struct) -> dict[str, Any]:
            return {"type_name": s.name, "fields": [f.description() for f in s.fields]}

        return {"type_description": desc(top),
                "referenced_type_descriptions": [desc(seen[n]) for n in sorted(seen)]}

    def definition_text(self, name: str) -> str:
        """A type's definition: its .msg file's text, or, for a part of a .srv or .action (which
        has no file of its own), its fields written out as .msg lines."""
        if _split(name)[1] == "msg":
            return self.path(name).read_text().rstrip("\n")
        return "\n".join(f.line() for f in self.struct(name).fields)

    def schema_text(self, name: str) -> str:
        """The ros2msg schema rosbag2 writes for a type: its definition, then each type it uses
        once, after a `MSG: pkg/Type` line."""
        parts = [self.definition_text(name)]
        seen, todo = {name}, [name]
        while todo:
            for f in self.struct(todo.pop(0)).fields:
                if f.base not in _TYPE_IDS and f.base not in seen:
                    seen.add(f.base)
                    todo.append(f.base)
                    pkg, _, base = f.base.split("/")
                    parts.append("=" * 80 + f"\nMSG: {pkg}/{base}\n" + self.definition_text(f.base))
        return "\n".join(parts) + "\n"

    def stamp_kind(self, name: str) -> str:
        """Where a message's stamp is: "first" when its first field is a Header or a Time,
        "first item" when that is a sequence of such (a TFMessage's transforms), else ""."""
        stamped = ("std_msgs/msg/Header", "builtin_interfaces/msg/Time")
        fields = self.struct(name).fields
        if not fields:
            return ""
        f = fields[0]
        if not f.array and f.base in stamped:
            return "first"
        if f.array == "unbounded" and f.base not in _TYPE_IDS and self.stamp_kind(f.base) == "first":
            return "first item"
        return ""

    def type_hash(self, name: str) -> str:
        """RIHS01_<sha256 hex> of a message, service or action, or of a struct a service or action defines."""
        got = self._hashes.get(name)
        if got is None:
            text = json.dumps(self.description(name), skipkeys=False, ensure_ascii=True, indent=None,
                              separators=(", ", ": "), sort_keys=False)
            got = self._hashes[name] = HASH_PREFIX + hashlib.sha256(text.encode()).hexdigest()
        return got


LIBRARY = Library()
