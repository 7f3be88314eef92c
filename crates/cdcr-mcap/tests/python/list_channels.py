"""Lists an MCAP file with Foxglove's Python reader (the `mcap` package), as JSON on stdout.

For each channel: its schema's name and encoding, its message encoding, the message count of
the summary's statistics, the messages actually read (every chunk decompressed), whether their
log times increase, and the messages that are not JSON or do not match the channel's JSON
Schema (checked here for the subset of JSON Schema that cdcr writes: type, properties,
required, items, maxItems, oneOf of consts). Then the header's profile and library, and the
metadata records with their keys.

    python list_channels.py FILE.mcap
"""

import json
import sys

from mcap.reader import make_reader

TYPES = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "boolean": lambda v: isinstance(v, bool),
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    # JSON has no NaN: a number the writer could not write is null.
    "number": lambda v: v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)),
}


def mismatches(schema, value, path="$"):
    """Where `value` breaks `schema` (the subset above), as a list of strings."""
    out = []
    kind = schema.get("type")
    if kind is not None and not TYPES[kind](value):
        return [f"{path}: {value!r} is not {kind}"]
    if "oneOf" in schema:
        if not any(option.get("const") == value for option in schema["oneOf"]):
            out.append(f"{path}: {value!r} is none of {[o.get('const') for o in schema['oneOf']]}")
    if kind == "object":
        for name in schema.get("required", []):
            if name not in value:
                out.append(f"{path}: no {name}")
        for name, sub in schema.get("properties", {}).items():
            if name in value:
                out.extend(mismatches(sub, value[name], f"{path}.{name}"))
        for name in value:
            if name not in schema.get("properties", {}):
                out.append(f"{path}: {name} is not in the schema")
    if kind == "array":
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            out.append(f"{path}: more than {schema['maxItems']} items")
        if "items" in schema:
            for i, item in enumerate(value):
                out.extend(mismatches(schema["items"], item, f"{path}[{i}]"))
    return out


def main(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        counts = summary.statistics.channel_message_counts
        schemas = {i: json.loads(s.data) for i, s in summary.schemas.items()}
        channels = {}
        for channel_id, channel in summary.channels.items():
            schema = summary.schemas[channel.schema_id]
            channels[channel.topic] = {
                "schema": schema.name,
                "schema_encoding": schema.encoding,
                "message_encoding": channel.message_encoding,
                "summary_count": counts.get(channel_id, 0),
                "read": 0,
                "increasing": True,
                "bad": [],
            }
        last = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            seen = channels[channel.topic]
            seen["read"] += 1
            if channel.topic in last and message.log_time <= last[channel.topic]:
                seen["increasing"] = False
            last[channel.topic] = message.log_time
            try:
                value = json.loads(message.data)
            except ValueError as e:
                seen["bad"].append(f"not JSON: {e}")
                continue
            seen["bad"].extend(mismatches(schemas[schema.id], value)[:3])
        metadata = {m.name: sorted(m.metadata) for m in reader.iter_metadata()}
    json.dump(
        {
            "profile": header.profile,
            "library": header.library,
            "channels": channels,
            "metadata": metadata,
        },
        sys.stdout,
        indent=1,
        sort_keys=True,
    )


if __name__ == "__main__":
    main(sys.argv[1])
