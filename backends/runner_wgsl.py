"""Executing generated WGSL: the file's compute kernel through wgpu (wgpu-native) on the first
adapter, Mesa's lavapipe (Vulkan on the CPU) on a machine without a GPU. The params go into the
uniform buffer at the offsets of the file's table (WGSL's uniform layout, std140's)."""

from __future__ import annotations

import numpy as np

from sdflang.diagnostics import error
from sdflang.program import Program
from sdflang.types import Type

from .emitter import Options, default_prefix, emit, symbol
from .target_glsl import std140_offsets

_WG: dict = {}
LOCAL = 64


def wgpu_adapter():
    """The first Vulkan adapter of wgpu (cached), or BackendUnavailable saying what is missing. Only
    the Vulkan backend is enabled: wgpu's OpenGL backend would open EGL displays beside moderngl's."""
    from .runners import BackendUnavailable

    if "adapter" in _WG:
        return _WG["adapter"]
    try:
        import wgpu
        from wgpu.backends.wgpu_native import extras
    except ImportError as exc:
        why = "is not installed" if isinstance(exc, ModuleNotFoundError) else f"does not import ({exc})"
        raise BackendUnavailable(f"the WGSL backend needs wgpu, which {why}: pip install 'sdflang[wgsl]'") from None
    import logging

    logging.getLogger("wgpu").setLevel(logging.ERROR)  # naga's notes on each shader
    try:
        extras.set_instance_extras(backends=["Vulkan"])
    except Exception:  # noqa: BLE001 - the instance exists already (set by an earlier caller)
        pass
    adapter = wgpu.gpu.request_adapter_sync(power_preference="low-power")
    if adapter is None:
        raise BackendUnavailable("wgpu finds no Vulkan adapter: install a Vulkan driver (Debian: mesa-vulkan-drivers, "
                                 "Mesa's lavapipe on the CPU)")
    _WG["adapter"] = adapter
    return adapter


def wgpu_device():
    """The device that runs the WGSL backend (cached)."""
    if "device" not in _WG:
        _WG.update(device=wgpu_adapter().request_device_sync(), pipelines={})
    return _WG["device"]


def uniform_bytes(program: Program, values: dict) -> bytes:
    """The params struct as the uniform buffer holds it: each field at its table offset, a mat3's
    three columns 16 bytes apart, the size rounded up to 16."""
    offsets, size = std140_offsets(program.params)
    buf = np.zeros(size // 4, dtype=np.float32)
    for info, at in zip(program.params, offsets):
        flat = np.asarray(values[info.name], dtype=np.float64)
        k = at // 4
        if info.type is Type.MAT3:
            for c in range(3):
                buf[k + 4 * c: k + 4 * c + 3] = flat.reshape(3, 3)[:, c]
        else:
            buf[k: k + flat.size] = flat
    return buf.tobytes()


def dispatch_size(n: int) -> tuple[int, int]:
    """The workgroups for n points: along x up to WebGPU's 65535 per dimension, then rows of them
    along y (the kernel's index is x + 64 y (workgroups along x))."""
    groups = (n + LOCAL - 1) // LOCAL
    return (groups, 1) if groups <= 65535 else (65535, (groups + 65534) // 65535)


def run_wgsl(program: Program, pts, entry, values, double, function: str = "eval", math: str = "fast") -> np.ndarray:
    if double:
        raise error("the WGSL backend is float only (no --double)")
    e = program.entry(entry)
    prefix = default_prefix(e.name)
    source = emit(program, e.name, Options("wgsl", math=math))
    entry_point = symbol(prefix, "kernel")
    if function != "eval":
        call = (f"{symbol(prefix, 'lipschitz')}({symbol(prefix, 'u')})" if function == "lipschitz"
                else f"{symbol(prefix, 'normalized')}(q, {symbol(prefix, 'u')})")
        pts_name, vals_name = symbol(prefix, "points"), symbol(prefix, "values")
        entry_point = "sdf_run"
        source += ("\n@compute @workgroup_size(64)\nfn sdf_run(@builtin(global_invocation_id) id: vec3<u32>, "
                   "@builtin(num_workgroups) groups: vec3<u32>) {\n"
                   f"    let i = id.x + id.y * groups.x * 64u;\n    if (i >= arrayLength(&{vals_name})) {{\n        return;\n    }}\n"
                   f"    let q = vec3<f32>({pts_name}[3u * i], {pts_name}[3u * i + 1u], {pts_name}[3u * i + 2u]);\n"
                   f"    {vals_name}[i] = {call};\n}}\n")
    p = np.ascontiguousarray(pts, dtype=np.float32)
    if len(p) == 0:
        return np.empty(0, dtype=np.float32)
    return run_wgsl_kernel(program, values, source, entry_point, p, len(p))


def run_wgsl_kernel(program: Program, values: dict, source: str, entry_point: str, data: np.ndarray,
                    n: int, per_item: int = 1) -> np.ndarray:
    """A compute kernel of ``source`` over n items: binding 0 the params' uniform, 1 ``data``
    (float32), 2 n * per_item float32 outputs (the item index x + 64 y, workgroups along x)."""
    dev = wgpu_device()
    import wgpu

    p = np.ascontiguousarray(data, dtype=np.float32)
    key = (source, entry_point)
    pipelines = _WG["pipelines"]
    if key not in pipelines:
        stage = wgpu.ShaderStage.COMPUTE
        bgl = dev.create_bind_group_layout(entries=[
            {"binding": 0, "visibility": stage, "buffer": {"type": "uniform"}},
            {"binding": 1, "visibility": stage, "buffer": {"type": "read-only-storage"}},
            {"binding": 2, "visibility": stage, "buffer": {"type": "storage"}}])
        try:
            module = dev.create_shader_module(code=source)
            pipe = dev.create_compute_pipeline(layout=dev.create_pipeline_layout(bind_group_layouts=[bgl]),
                                               compute={"module": module, "entry_point": entry_point})
        except Exception as exc:  # noqa: BLE001 - wgpu raises its own errors for invalid shaders
            raise AssertionError(f"the generated WGSL does not compile: {exc}") from None
        pipelines[key] = (pipe, bgl)
    pipe, bgl = pipelines[key]
    usage = wgpu.BufferUsage
    ubo = dev.create_buffer_with_data(data=uniform_bytes(program, values), usage=usage.UNIFORM)
    pbuf = dev.create_buffer_with_data(data=p.tobytes(), usage=usage.STORAGE)
    vbuf = dev.create_buffer(size=4 * n * per_item, usage=usage.STORAGE | usage.COPY_SRC)
    group = dev.create_bind_group(layout=bgl, entries=[
        {"binding": 0, "resource": {"buffer": ubo}}, {"binding": 1, "resource": {"buffer": pbuf}},
        {"binding": 2, "resource": {"buffer": vbuf}}])
    enc = dev.create_command_encoder()
    cp = enc.begin_compute_pass()
    cp.set_pipeline(pipe)
    cp.set_bind_group(0, group)
    cp.dispatch_workgroups(*dispatch_size(n))
    cp.end()
    dev.queue.submit([enc.finish()])
    return np.frombuffer(dev.queue.read_buffer(vbuf), dtype=np.float32).copy()
