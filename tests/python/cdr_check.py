#!/usr/bin/env python3
"""Checks our CDR bytes and message definitions against independent implementations.

Usage: cdr_check.py DIR

DIR is written by tests/tests/cdr_independent.rs: manifest.json, a list of
{"type": "pkg/msg/Type", "stem": "pkg__Type", "definition": "<our ros2msg text>"},
and for each entry STEM.cdr (our encoding of a sample value) and STEM.json (that
value through serde_json, field names as in ROS).

Tools (pinned in scripts/requirements-test.txt): rosbags 0.11.9, mcap-ros2-support
0.6.0. Neither shares code with ours.

Checks, each mismatch reported with the type and the field path:
1. Standard types (the packages in STANDARD): our definition's fields and constants
   equal those of rosbags' own ROS 2 Humble typestore, for the type and for every
   dependency in its definition. Autoware and v2xpnp_msgs types are not in that
   typestore: ours are registered into it (their standard dependencies stay rosbags').
2. rosbags decodes our bytes (with the typestore's definitions) to the JSON value,
   field by field, floats exactly (float32 fields compared after rounding the JSON
   value to float32).
3. rosbags re-encodes what it decoded to exactly our bytes.
4. mcap-ros2-support decodes our bytes with our definition text to the JSON value,
   and re-encodes its result to exactly our bytes. (Its builtin_interfaces Time and
   Duration have `uint32 sec`, not int32: `sec` is compared modulo 2^32.)

Exits 0 when everything agrees, 1 on any mismatch, 2 on bad usage.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

# Packages whose definitions must be the real ROS 2 ones (SPEC section 3).
STANDARD = {
    "builtin_interfaces",
    "std_msgs",
    "geometry_msgs",
    "sensor_msgs",
    "nav_msgs",
    "tf2_msgs",
    "rosgraph_msgs",
    "visualization_msgs",
    "unique_identifier_msgs",
    "diagnostic_msgs",
    "rcl_interfaces",
}

INTS = {"bool", "byte", "char", "int8", "uint8", "int16", "uint16", "int32", "uint32",
        "int64", "uint64"}


def pkg_of(typename: str) -> str:
    return typename.split("/", 1)[0]


def render(desc: tuple) -> str:
    """A field type as .msg text, from rosbags' (nodetype, details)."""
    nodetype, details = desc
    if nodetype == Nodetype.BASE:
        base, bound = details
        return f"{base}<={bound}" if bound else base
    if nodetype == Nodetype.NAME:
        return details.replace("/msg/", "/")
    sub, size = details
    if nodetype == Nodetype.ARRAY:
        return f"{render(sub)}[{size}]"
    return f"{render(sub)}[<={size}]" if size else f"{render(sub)}[]"


def render_fields(fields: list) -> list[str]:
    return [f"{render(desc)} {name}" for name, desc in fields]


def compare_definitions(ours: dict, store: Typestore, origin: str, errors: list[str]) -> None:
    """Check 1: our parsed standard types against the typestore's own."""
    for name, parsed in sorted(ours.items()):
        if pkg_of(name) not in STANDARD:
            continue
        consts, fields = parsed[0], parsed[1]
        if name not in store.fielddefs:
            errors.append(f"{origin}: {name}: not a ROS 2 Humble type")
            continue
        their_consts, their_fields = store.fielddefs[name][0], store.fielddefs[name][1]
        if list(fields) != list(their_fields):
            a, b = render_fields(fields), render_fields(their_fields)
            diff = [f"  field {i}: ours `{x}`, Humble `{y}`"
                    for i, (x, y) in enumerate(zip(a, b)) if x != y]
            if len(a) != len(b):
                diff.append(f"  ours has {len(a)} fields, Humble {len(b)}")
            errors.append(f"{origin}: {name}: fields differ from Humble:\n" + "\n".join(diff)
                          + f"\n  ours:   {a}\n  Humble: {b}")
        if sorted(map(tuple, consts)) != sorted(map(tuple, their_consts)):
            errors.append(f"{origin}: {name}: constants differ from Humble:\n"
                          f"  ours:   {consts}\n  Humble: {their_consts}")


def as_list(value: Any) -> list:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (bytes, bytearray, memoryview)):
        return list(bytes(value))
    return list(value)


def field_value(msg: Any, name: str) -> Any:
    if hasattr(msg, name):
        return getattr(msg, name)
    return getattr(msg, name + "_")  # rosbags renames fields that are Python keywords


class Walker:
    """Compares a decoded message with the JSON value along the typestore's fields."""

    def __init__(self, store: Typestore, tool: str, errors: list[str], sec_mod_2_32: bool):
        self.store = store
        self.tool = tool
        self.errors = errors
        self.sec_mod_2_32 = sec_mod_2_32

    def fail(self, typename: str, path: str, msg: str) -> None:
        self.errors.append(f"{self.tool}: {typename}: {path or '<root>'}: {msg}")

    def message(self, top: str, typename: str, actual: Any, expected: Any, path: str) -> None:
        fields = self.store.fielddefs[typename][1]
        if not isinstance(expected, dict):
            self.fail(top, path, f"JSON has {expected!r}, not a {typename} object")
            return
        names = [name for name, _ in fields]
        if set(names) != set(expected):
            self.fail(top, path, f"JSON fields {sorted(expected)} != {typename} fields {names}")
        for name, desc in fields:
            sub = f"{path}.{name}" if path else name
            if name not in expected:
                continue
            try:
                value = field_value(actual, name)
            except AttributeError:
                self.fail(top, sub, "missing in the decoded message")
                continue
            self.value(top, typename, name, desc, value, expected[name], sub)

    def value(self, top: str, parent: str, name: str, desc: tuple, actual: Any,
              expected: Any, path: str) -> None:
        nodetype, details = desc
        if nodetype == Nodetype.BASE:
            self.scalar(top, parent, name, details[0], actual, expected, path)
        elif nodetype == Nodetype.NAME:
            self.message(top, details, actual, expected, path)
        else:
            sub, size = details
            actual_list = as_list(actual)
            if not isinstance(expected, list):
                self.fail(top, path, f"JSON has {expected!r}, not a list")
                return
            if nodetype == Nodetype.ARRAY and len(actual_list) != size:
                self.fail(top, path, f"fixed array of {len(actual_list)}, declared {size}")
            if len(actual_list) != len(expected):
                self.fail(top, path, f"decoded {len(actual_list)} elements, ours {len(expected)}")
                return
            for i, (a, e) in enumerate(zip(actual_list, expected)):
                self.value(top, parent, name, sub, a, e, f"{path}[{i}]")

    def scalar(self, top: str, parent: str, name: str, base: str, actual: Any,
               expected: Any, path: str) -> None:
        if base == "float32":
            want = float(np.float32(expected))
            ok = float(actual) == want
        elif base in ("float64", "float128"):
            want = float(expected)
            ok = float(actual) == want
        elif base == "bool":
            want = expected
            ok = isinstance(expected, bool) and bool(actual) == expected
        elif base in INTS:
            want = expected
            ok = int(actual) == expected
            if (not ok and self.sec_mod_2_32 and name == "sec"
                    and parent in ("builtin_interfaces/msg/Time",
                                   "builtin_interfaces/msg/Duration")):
                ok = int(actual) == expected % 2**32
        else:
            want = expected
            ok = actual == expected
        if not ok:
            self.fail(top, path, f"decoded {actual!r} ({base}), ours {want!r}")


def first_difference(a: bytes, b: bytes) -> str:
    for i, (x, y) in enumerate(zip(a, b)):
        if x != y:
            return (f"first difference at buffer offset {i} (body {i - 4}): "
                    f"{a[i:i + 8].hex(' ')} vs ours {b[i:i + 8].hex(' ')}")
    return f"lengths {len(a)} vs ours {len(b)}"


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    root = Path(argv[1])
    manifest = json.loads((root / "manifest.json").read_text())
    errors: list[str] = []

    store = get_typestore(Stores.ROS2_HUMBLE)

    # 1. Definitions; collect ours for the packages rosbags does not know.
    custom: dict[str, Any] = {}
    for entry in manifest:
        parsed = get_types_from_msg(entry["definition"], entry["type"])
        compare_definitions(parsed, store, entry["type"], errors)
        for name, value in parsed.items():
            if pkg_of(name) not in STANDARD:
                custom[name] = value
    store.register(custom)

    rosbags_walk = Walker(store, "rosbags", errors, sec_mod_2_32=False)
    mcap_walk = Walker(store, "mcap_ros2", errors, sec_mod_2_32=True)
    checked = 0
    for entry in manifest:
        typename, stem = entry["type"], entry["stem"]
        raw = (root / f"{stem}.cdr").read_bytes()
        expected = json.loads((root / f"{stem}.json").read_text())
        if typename not in store.fielddefs:
            errors.append(f"{typename}: unknown to the typestore")
            continue

        # 2, 3. rosbags.
        try:
            msg = store.deserialize_cdr(raw, typename)
        except Exception as e:  # noqa: BLE001 - any failure is a finding
            errors.append(f"rosbags: {typename}: cannot decode our bytes: {e!r}")
        else:
            rosbags_walk.message(typename, typename, msg, expected, "")
            again = bytes(store.serialize_cdr(msg, typename))
            if again != raw:
                errors.append(f"rosbags: {typename}: re-encoding differs from our bytes: "
                              + first_difference(again, raw))

        # 4. mcap-ros2-support, with our definition text.
        try:
            decoded = generate_dynamic(typename, entry["definition"])[typename](raw)
            again = serialize_dynamic(typename, entry["definition"])[typename](decoded)
        except Exception as e:  # noqa: BLE001
            errors.append(f"mcap_ros2: {typename}: cannot decode or re-encode: {e!r}")
        else:
            mcap_walk.message(typename, typename, decoded, expected, "")
            if again != raw:
                errors.append(f"mcap_ros2: {typename}: re-encoding differs from our bytes: "
                              + first_difference(again, raw))
        checked += 1

    if errors:
        for e in errors:
            print(f"MISMATCH {e}")
        print(f"cdr_check: {len(errors)} mismatches in {checked} types")
        return 1
    print(f"cdr_check: {checked} types agree with rosbags {store_version()} (Humble "
          f"typestore) and mcap-ros2-support")
    return 0


def store_version() -> str:
    from importlib.metadata import version

    return version("rosbags")


if __name__ == "__main__":
    sys.exit(main(sys.argv))
