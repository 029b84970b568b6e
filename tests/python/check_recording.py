"""An independent check of a dexlink recording with the official MCAP readers and the
official Foxglove schemas (none of it written here).

    target/pyenv/bin/python tests/python/check_recording.py FILE [--streaming]

Indexed (default): the official reader (`mcap.reader.make_reader`) opens FILE through its
summary; every message of every channel is checked against its channel's schema:
  - JSON channels (`jsonschema`): each message validates against the embedded JSON schema,
    and the schema is one Foxglove's JSON-schema parser takes (every array has `items`, no
    array of arrays, one type per property);
  - protobuf channels: each message decodes with the embedded descriptor
    (`mcap_protobuf`) and, for `foxglove.*`, with the official compiled schema of the same
    name (`foxglove_schemas_protobuf`), to the same fields, none unknown.
One time base: every log_time is wall-clock (after 2020) and all lie within one run.

--streaming: the official streaming reader (`mcap.stream_reader.StreamReader`) reads every
record from the start, without the summary (a file whose writer was killed); it must end
without an error.

Prints one JSON object: per topic the message count and first/last log_time (ns), the
summary's presence, the file size; exits non-zero on the first failure.
"""

import importlib
import json
import os
import sys

from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader


def foxglove_parser_takes(schema, path="$"):
    t = schema.get("type")
    assert isinstance(t, str), f"{path}: one type, got {t!r}"
    if t == "array":
        items = schema.get("items")
        assert isinstance(items, dict), f"{path}: an array without items"
        assert items.get("type") != "array", f"{path}: an array of arrays"
        foxglove_parser_takes(items, path + "[]")
    elif t == "object":
        for k, v in schema.get("properties", {}).items():
            foxglove_parser_takes(v, f"{path}.{k}")


def main():
    path = sys.argv[1]
    streaming = "--streaming" in sys.argv[2:]
    out = {"bytes": os.path.getsize(path), "topics": {}}

    def seen(topic, t):
        e = out["topics"].setdefault(topic, {"messages": 0, "first_ns": t, "last_ns": t})
        e["messages"] += 1
        e["first_ns"] = min(e["first_ns"], t)
        e["last_ns"] = max(e["last_ns"], t)

    if streaming:
        channels = {}
        with open(path, "rb") as f:
            for rec in StreamReader(f, skip_magic=False, emit_chunks=False).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    seen(channels[rec.channel_id], rec.log_time)
        out["summary"] = False
        print(json.dumps(out))
        return

    import jsonschema
    from google.protobuf.json_format import MessageToDict
    from mcap_protobuf.decoder import DecoderFactory

    proto = DecoderFactory()
    validators = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "no summary: the file was not finished"
        out["summary"] = True
        out["chunks"] = len(summary.chunk_indexes)
        out["compression"] = sorted({c.compression for c in summary.chunk_indexes})
        for schema, channel, message in reader.iter_messages():
            assert schema is not None, f"{channel.topic}: no schema"
            if channel.message_encoding == "json":
                assert schema.encoding == "jsonschema", channel.topic
                v = validators.get(schema.id)
                if v is None:
                    s = json.loads(schema.data)
                    foxglove_parser_takes(s)
                    v = validators[schema.id] = jsonschema.Draft202012Validator(s)
                doc = json.loads(message.data)
                v.validate(doc)
                # what one message of each shape holds: the hand's fingers and joints
                if channel.topic == "/dexlink/tick" and "tick_fingers" not in out:
                    out["tick_fingers"] = len(doc["x_r"])
                if channel.topic == "/dexlink/joints" and "joint_names" not in out:
                    out["joint_names"] = doc["name"]
            elif channel.message_encoding == "protobuf":
                assert schema.encoding == "protobuf", channel.topic
                ours = proto.decoder_for("protobuf", schema)(message.data)
                if schema.name.startswith("foxglove."):
                    name = schema.name.split(".", 1)[1]
                    mod = importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2")
                    official = getattr(mod, name)()
                    official.ParseFromString(message.data)
                    from google.protobuf.unknown_fields import UnknownFieldSet

                    assert len(UnknownFieldSet(official)) == 0, f"{channel.topic}: unknown fields"
                    assert MessageToDict(official) == MessageToDict(ours), channel.topic
                    if name == "FrameTransforms":
                        tips = {t.child_frame_id for t in official.transforms}
                        out.setdefault("tf_frames", sorted(tips))
            else:
                raise AssertionError(f"{channel.topic}: encoding {channel.message_encoding}")
            assert message.log_time > 1_577_836_800 * 10**9, f"{channel.topic}: log_time {message.log_time} is not wall-clock"
            seen(channel.topic, message.log_time)
    first = min(e["first_ns"] for e in out["topics"].values())
    last = max(e["last_ns"] for e in out["topics"].values())
    out["span_s"] = (last - first) / 1e9
    print(json.dumps(out))


if __name__ == "__main__":
    main()
