"""Foxglove's messages read back with Foxglove's own published schemas.

The run log's ``foxglove.*`` channels are written by Foxglove's SDK; here they are decoded by a
different implementation of the same published definitions: the precompiled protobuf classes of
``foxglove-schemas-protobuf`` (Foxglove's package, on Google's protobuf runtime).  A message
passes when it parses and, encoded again by that runtime, gives back the very bytes that were
written: nothing in it is unknown to the official schema, nothing is lost.  The schema a log
carries for each channel is held against the official one too (:func:`check_schema`).
"""

from __future__ import annotations

import importlib

from google.protobuf import descriptor_pb2


def official(schema_name: str):
    """The official message class of ``foxglove.<Name>``."""
    assert schema_name.startswith("foxglove."), schema_name
    name = schema_name.split(".", 1)[1]
    return getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"), name)


def decode(schema_name: str, data: bytes):
    """``data`` parsed by the official class; asserts the bytes survive a round trip."""
    msg = official(schema_name)()
    msg.ParseFromString(data)
    assert msg.SerializeToString(deterministic=True) == bytes(data), f"{schema_name}: not the official encoding"
    return msg


def check_schema(schema) -> None:
    """An MCAP schema record of ``foxglove.<Name>``: protobuf, its file descriptor set holding
    the official definition of the message and of every message it uses, field for field."""
    assert schema.encoding == "protobuf", schema.encoding
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    written = {f"{f.package}.{m.name}": m for f in fds.file for m in f.message_type}
    todo, seen = [official(schema.name).DESCRIPTOR], set()
    while todo:
        d = todo.pop()
        if d.full_name in seen or d.full_name.startswith("google.protobuf."):
            continue
        seen.add(d.full_name)
        want = descriptor_pb2.DescriptorProto()
        d.CopyToProto(want)
        got = written.get(d.full_name)
        assert got is not None, f"{schema.name}: the log's schema lacks {d.full_name}"
        assert [(f.name, f.number, f.type, f.label, f.type_name.lstrip(".")) for f in got.field] == \
               [(f.name, f.number, f.type, f.label, f.type_name.lstrip(".")) for f in want.field], d.full_name
        todo += [f.message_type for f in d.fields if f.message_type is not None]


def read(path, topics):
    """[(log time s, topic, official message)] of the ``foxglove.*`` channels among ``topics``."""
    from mcap.reader import make_reader
    out = []
    with open(path, "rb") as fh:
        for schema, ch, m in make_reader(fh).iter_messages(topics=list(topics)):
            out.append((m.log_time / 1e9, ch.topic, decode(schema.name, m.data)))
    return out


def log_entries(path):
    """[(log time s, level, message text)] of ``/log``."""
    return [(t, msg.level, msg.message) for t, _, msg in read(path, ["/log"])]
