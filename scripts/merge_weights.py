#!/usr/bin/env python3
"""Merges two safetensors files of the same network (no dependencies).

    scripts/merge_weights.py OUT.safetensors BASE.safetensors FROM.safetensors PREFIX [PREFIX ...]
    scripts/merge_weights.py --drop OUT.safetensors BASE.safetensors PREFIX [PREFIX ...]

OUT holds every tensor of BASE, except those whose name starts with one of the
PREFIXes, which come from FROM (names, dtypes and shapes must match). Used to start a
fusion stage from one run's backbone and another run's fusion side (the run log in
models/weights/README.md says where). With `--drop`, OUT is BASE without the tensors
whose name starts with a PREFIX (a variant of the network without that part, such as
the map-free ablations of scripts/ablations.sh). Written here because the format is a
JSON header and raw bytes, and no package of the test venv reads it.
"""
import json
import struct
import sys


def read(path):
    with open(path, "rb") as f:
        data = f.read()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + n])
    body = data[8 + n:]
    meta = header.pop("__metadata__", None)
    tensors = {}
    for name, info in header.items():
        a, b = info["data_offsets"]
        tensors[name] = (info["dtype"], info["shape"], body[a:b])
    return tensors, meta


def main():
    if len(sys.argv) < 5:
        sys.exit(__doc__)
    if sys.argv[1] == "--drop":
        out, base_path, prefixes = sys.argv[2], sys.argv[3], sys.argv[4:]
        base, meta = read(base_path)
        dropped = [n for n in base if any(n.startswith(p) for p in prefixes)]
        if not dropped:
            sys.exit(f"merge_weights: {base_path} has no tensor starting with {prefixes}")
        for n in dropped:
            del base[n]
        write(out, base, meta)
        print(f"{out}: {len(base)} tensors of {base_path}, {len(dropped)} dropped")
        return
    out, base_path, from_path, prefixes = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
    base, meta = read(base_path)
    other, _ = read(from_path)
    taken = 0
    for name in base:
        if any(name.startswith(p) for p in prefixes):
            if name not in other:
                sys.exit(f"merge_weights: {from_path} lacks tensor `{name}`")
            if other[name][:2] != base[name][:2]:
                sys.exit(f"merge_weights: `{name}` is {other[name][:2]} in {from_path}, "
                         f"{base[name][:2]} in {base_path}")
            base[name] = other[name]
            taken += 1
    write(out, base, meta)
    print(f"{out}: {taken} tensors from {from_path}, {len(base) - taken} from {base_path}")


def write(out, base, meta):
    header, chunks, offset = {}, [], 0
    if meta:
        header["__metadata__"] = meta
    for name in sorted(base):
        dtype, shape, raw = base[name]
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": [offset, offset + len(raw)]}
        chunks.append(raw)
        offset += len(raw)
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * (-len(h) % 8)
    with open(out, "wb") as f:
        f.write(struct.pack("<Q", len(h)) + h + b"".join(chunks))


if __name__ == "__main__":
    main()
