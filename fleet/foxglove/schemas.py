"""Foxglove's JSON Schemas, made from the schema definitions foxglove-sdk ships.

foxglove-sdk (PyPI, 0.30) ships each of Foxglove's well-known schemas as a
protobuf file-descriptor set (``foxglove.messages.SceneUpdate.get_schema()``)
and no JSON Schema. Foxglove publishes the JSON Schemas of the same types
(npm ``@foxglove/schemas``, ``jsonschema``), generated from the same
definitions. :func:`json_schema` rebuilds them from the SDK's descriptors
with the conventions of those files:

- every field is listed and required;
- ``google.protobuf.Timestamp`` is ``{"sec", "nsec"}`` titled ``time``, and
  ``Duration`` the same titled ``duration`` (sec signed);
- unsigned integers have ``minimum: 0``; bytes are base64 strings;
- an enum is a ``oneOf`` of ``{"title": NAME, "const": value}``, titled with
  Foxglove's name for it (:data:`ENUM_TITLES`).

What the descriptors do not carry is left out: the field descriptions, and
for some other types fixed array lengths and optional fields. So only the
schemas fleet writes (:data:`SUPPORTED`) are served; for these the result is
equal to ``@foxglove/schemas`` 2.1.0's files with their descriptions taken
out, which a test checks where that package is at hand (CI fetches it).
"""

from __future__ import annotations

import json
from functools import cache

from google.protobuf import descriptor_pb2

SUPPORTED = ("foxglove.FrameTransforms", "foxglove.SceneUpdate", "foxglove.PosesInFrame")
# Foxglove's own names for the nested enums (the protobuf names are Message.Type)
ENUM_TITLES = {
    "foxglove.LinePrimitive.Type": "foxglove.LineType",
    "foxglove.SceneEntityDeletion.Type": "foxglove.SceneEntityDeletionType",
}
_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_DURATION = {"type": "object", "title": "duration",
             "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_WELL_KNOWN = {"google.protobuf.Timestamp": _TIME, "google.protobuf.Duration": _DURATION}
_F = descriptor_pb2.FieldDescriptorProto
_NUMBER = {_F.TYPE_DOUBLE, _F.TYPE_FLOAT}
_SIGNED = {_F.TYPE_INT32, _F.TYPE_INT64, _F.TYPE_SINT32, _F.TYPE_SINT64, _F.TYPE_SFIXED32, _F.TYPE_SFIXED64}
_UNSIGNED = {_F.TYPE_UINT32, _F.TYPE_UINT64, _F.TYPE_FIXED32, _F.TYPE_FIXED64}


class _Definitions:
    """The messages and enums of one file-descriptor set, by full name."""

    def __init__(self, data: bytes) -> None:
        files = descriptor_pb2.FileDescriptorSet.FromString(data).file
        self.messages: dict[str, descriptor_pb2.DescriptorProto] = {}
        self.enums: dict[str, descriptor_pb2.EnumDescriptorProto] = {}
        for file in files:
            self._collect(file.package, file.message_type, file.enum_type)

    def _collect(self, scope: str, messages: object, enums: object) -> None:
        for enum in enums:  # type: ignore[attr-defined]
            self.enums[f"{scope}.{enum.name}"] = enum
        for message in messages:  # type: ignore[attr-defined]
            name = f"{scope}.{message.name}"
            self.messages[name] = message
            self._collect(name, message.nested_type, message.enum_type)

    def message(self, name: str) -> dict:
        if name in _WELL_KNOWN:
            return json.loads(json.dumps(_WELL_KNOWN[name]))  # a copy: the result is built on
        message = self.messages[name]
        properties = {field.name: self._field(field) for field in message.field}
        return {"title": name, "type": "object", "properties": properties, "required": list(properties)}

    def _field(self, field: descriptor_pb2.FieldDescriptorProto) -> dict:
        if field.type == _F.TYPE_MESSAGE:
            item = self.message(field.type_name.lstrip("."))
        elif field.type == _F.TYPE_ENUM:
            name = field.type_name.lstrip(".")
            item = {"title": ENUM_TITLES.get(name, name),
                    "oneOf": [{"title": value.name, "const": value.number} for value in self.enums[name].value]}
        elif field.type in _NUMBER:
            item = {"type": "number"}
        elif field.type in _SIGNED:
            item = {"type": "integer"}
        elif field.type in _UNSIGNED:
            item = {"type": "integer", "minimum": 0}
        elif field.type == _F.TYPE_BOOL:
            item = {"type": "boolean"}
        elif field.type == _F.TYPE_STRING:
            item = {"type": "string"}
        elif field.type == _F.TYPE_BYTES:
            item = {"type": "string", "contentEncoding": "base64"}
        else:
            raise ValueError(f"field {field.name}: protobuf type {field.type} has no JSON Schema here")
        if field.label == _F.LABEL_REPEATED:
            return {"type": "array", "items": item}
        return item


def json_schema(schema_name: str) -> dict:
    """Foxglove's JSON Schema of `schema_name` (e.g. ``"foxglove.SceneUpdate"``), from foxglove-sdk's definition
    (a new dict each call).

    Raises
    ------
    ValueError
        If `schema_name` is not one of :data:`SUPPORTED`.
    """
    return json.loads(json_schema_bytes(schema_name))


@cache
def json_schema_bytes(schema_name: str) -> bytes:
    """:func:`json_schema` serialised, as a channel's ``jsonschema`` schema data (made once per name)."""
    import foxglove.messages

    if schema_name not in SUPPORTED:
        raise ValueError(f"no JSON Schema for {schema_name!r} here: only {', '.join(SUPPORTED)}")
    cls = getattr(foxglove.messages, schema_name.removeprefix("foxglove."))
    return json.dumps(_Definitions(cls.get_schema().data).message(schema_name), separators=(",", ":")).encode()
