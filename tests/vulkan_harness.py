"""Run `--glsl-mode vulkan` output as Vulkan SPIR-V: glslangValidator -V compiles a compute shader
made of the generated file and a main that writes P_sdf at each point, and wgpu (wgpu-native)
runs it on the first Vulkan adapter, Mesa's lavapipe on a machine without a GPU (Debian's
mesa-vulkan-drivers). The params are written into the uniform block (or the push constants) at
the offsets of the file's own params table, so the table is exercised too.
"""

from __future__ import annotations

import json
import re
import subprocess
import tempfile
from pathlib import Path

import numpy as np

TABLE_RE = re.compile(r"^// sdflang params \(JSON[^)]*\): (.*)$", re.M)
BLOCK_SIZE_RE = re.compile(r"the block's one member, (\d+) bytes")
LOCAL = 64


def compute_shader(text: str, prefix: str) -> str:
    """The generated file and a main: point i in v[i].xyz, its value into v[i].w."""
    return text + (f"\nlayout(local_size_x = {LOCAL}) in;\n"
                   "layout(std430, set = 0, binding = 1) buffer sdf_test_points { vec4 v[]; };\n"
                   f"void main() {{ uint i = gl_GlobalInvocationID.x; v[i].w = {prefix}_sdf(v[i].xyz); }}\n")


def spirv(source: str, glslang: str, reflect: bool = False) -> tuple[bytes, str]:
    """glslangValidator -V of a compute shader: the SPIR-V and (reflect=True) its reflection dump."""
    with tempfile.TemporaryDirectory(prefix="sdflang-vk-") as tmp:
        src, out = Path(tmp) / "entry.comp", Path(tmp) / "entry.spv"
        src.write_text(source, encoding="utf-8")
        args = [glslang, "-V", *(["-q"] if reflect else []), str(src), "-o", str(out)]
        proc = subprocess.run(args, capture_output=True, text=True)
        if proc.returncode != 0:
            raise AssertionError(f"glslangValidator -V fails:\n{proc.stdout}\n{proc.stderr}")
        return out.read_bytes(), proc.stdout


def params_bytes(text: str, values: dict | None = None) -> bytes:
    """The std140 bytes of the params struct, from the file's table: each param's value (its
    default unless given) at its offset; a mat3's columns 16 bytes apart."""
    rows = json.loads(TABLE_RE.search(text).group(1))
    size = int(BLOCK_SIZE_RE.search(text).group(1))
    buf = np.zeros(size // 4, dtype=np.float32)
    for row in rows:
        v = np.asarray((values or {}).get(row["name"], row["default"]), dtype=np.float64)
        at = row["offset"] // 4
        if row["type"] == "mat3":
            m = v.reshape(3, 3)  # rows
            for c in range(3):
                buf[at + 4 * c: at + 4 * c + 3] = m[:, c]
        else:
            buf[at: at + v.size] = v.ravel()
    return buf.tobytes()


def adapter():
    """The first Vulkan adapter wgpu finds (lavapipe here): the WGSL backend's."""
    from sdflang.backends.runner_wgsl import wgpu_adapter

    return wgpu_adapter()


def run(code: bytes, points: np.ndarray, params: bytes, push: bool) -> np.ndarray:
    """Run the SPIR-V on the points (uniform block at set 0, binding 0, or push constants)."""
    import wgpu

    ad = adapter()
    features = ["immediates"] if push else []
    limits = {"max-immediate-size": len(params)} if push else {}
    dev = ad.request_device_sync(required_features=features, required_limits=limits)
    n = -(-len(points) // LOCAL) * LOCAL
    pts = np.zeros((n, 4), np.float32)
    pts[: len(points), :3] = points
    storage = dev.create_buffer_with_data(data=pts.tobytes(), usage=wgpu.BufferUsage.STORAGE | wgpu.BufferUsage.COPY_SRC)
    entries = [{"binding": 1, "visibility": wgpu.ShaderStage.COMPUTE, "buffer": {"type": "storage"}}]
    if not push:
        entries.insert(0, {"binding": 0, "visibility": wgpu.ShaderStage.COMPUTE, "buffer": {"type": "uniform"}})
    bgl = dev.create_bind_group_layout(entries=entries)
    layout = dev.create_pipeline_layout(bind_group_layouts=[bgl], immediate_size=len(params) if push else 0)
    pipe = dev.create_compute_pipeline(layout=layout, compute={"module": dev.create_shader_module(code=code),
                                                               "entry_point": "main"})
    resources = [{"binding": 1, "resource": {"buffer": storage, "offset": 0, "size": pts.nbytes}}]
    if not push:
        ubo = dev.create_buffer_with_data(data=params, usage=wgpu.BufferUsage.UNIFORM)
        resources.insert(0, {"binding": 0, "resource": {"buffer": ubo, "offset": 0, "size": len(params)}})
    group = dev.create_bind_group(layout=bgl, entries=resources)
    enc = dev.create_command_encoder()
    cp = enc.begin_compute_pass()
    cp.set_pipeline(pipe)
    cp.set_bind_group(0, group)
    if push:
        cp.set_immediates(0, params, 0, len(params))
    cp.dispatch_workgroups(n // LOCAL)
    cp.end()
    dev.queue.submit([enc.finish()])
    out = np.frombuffer(dev.queue.read_buffer(storage), np.float32).reshape(n, 4)
    return out[: len(points), 3].copy()
