"""A WebGPU host of generated WGSL, in Python with wgpu (the WebGPU API over wgpu-native).

    sdfc compile FILE.sdf --target wgsl --prefix scene -o scene.wgsl
    python run.py scene.wgsl POINTS.npy VALUES.npy [NAME=VALUE ...]

It uses the file as it is: the params table (the `// sdflang params (JSON; ...)` line) gives each
field's offset in the uniform buffer and its default; `scene_kernel` reads the points at
@group(0) @binding(1) (x, y, z interleaved) and writes one value per point at binding 2. A
browser host does the same with `navigator.gpu` (the calls have the same names in JavaScript).
"""

from __future__ import annotations

import json
import re
import sys

import numpy as np
import wgpu


def uniform_bytes(source: str, values: dict[str, list[float]]) -> bytes:
    """The params at the table's offsets: a float, vec2 or vec3 as its components, a mat3 as three
    columns 16 bytes apart; the buffer is the size the file states."""
    rows = json.loads(re.search(r"^// sdflang params \(JSON[^)]*\): (.*)$", source, re.M).group(1))
    size = int(re.search(r"the params \((\d+) bytes", source).group(1))
    buf = np.zeros(size // 4, dtype=np.float32)
    for row in rows:
        v = np.asarray(values.get(row["name"], row["default"]), dtype=np.float32)
        at = row["offset"] // 4
        if row["type"] == "mat3":
            for c in range(3):  # the table's default is rows; WGSL keeps columns
                buf[at + 4 * c: at + 4 * c + 3] = v.reshape(3, 3)[:, c]
        else:
            buf[at: at + v.size] = v.ravel()
    return buf.tobytes()


def run(source: str, prefix: str, points: np.ndarray, values: dict | None = None) -> tuple[np.ndarray, str]:
    """The values at the points, and the adapter's name."""
    adapter = wgpu.gpu.request_adapter_sync(power_preference="high-performance")
    device = adapter.request_device_sync()
    pipeline = device.create_compute_pipeline(
        layout="auto", compute={"module": device.create_shader_module(code=source), "entry_point": f"{prefix}_kernel"})
    pts = np.ascontiguousarray(points, dtype=np.float32)
    n = len(pts)
    usage = wgpu.BufferUsage
    params = device.create_buffer_with_data(data=uniform_bytes(source, values or {}), usage=usage.UNIFORM)
    point_buf = device.create_buffer_with_data(data=pts.tobytes(), usage=usage.STORAGE)
    value_buf = device.create_buffer(size=4 * n, usage=usage.STORAGE | usage.COPY_SRC)
    group = device.create_bind_group(layout=pipeline.get_bind_group_layout(0), entries=[
        {"binding": 0, "resource": {"buffer": params}}, {"binding": 1, "resource": {"buffer": point_buf}},
        {"binding": 2, "resource": {"buffer": value_buf}}])
    encoder = device.create_command_encoder()
    compute = encoder.begin_compute_pass()
    compute.set_pipeline(pipeline)
    compute.set_bind_group(0, group)
    groups = (n + 63) // 64  # 64 points a workgroup; at most 65535 along x, then rows along y
    compute.dispatch_workgroups(*((groups, 1) if groups <= 65535 else (65535, (groups + 65534) // 65535)))
    compute.end()
    device.queue.submit([encoder.finish()])
    return np.frombuffer(device.queue.read_buffer(value_buf), dtype=np.float32).copy(), adapter.info.get("device", "?")


def main(argv: list[str]) -> int:
    if len(argv) < 3:
        print("usage: run.py FILE.wgsl POINTS.npy VALUES.npy [NAME=VALUE ...]", file=sys.stderr)
        return 2
    source = open(argv[0], encoding="utf-8").read()
    prefix = re.search(r"^fn (\w+)_kernel\(", source, re.M).group(1)
    values = {}
    for item in argv[3:]:
        name, _, text = item.partition("=")
        values[name] = [float(x) for x in text.split(",")]
    out, device = run(source, prefix, np.load(argv[1]), values)
    np.save(argv[2], out)
    print(f"{len(out)} values on {device}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
