"""The README's picture of a mesh rendered back: `sdfc mesh` of the rock pile, read by trimesh,
rasterized by OpenGL (moderngl on a headless EGL context) with flat shading.

Run: .venv/bin/python scripts/mesh_picture.py [-o spec/geometry_mesh.png] [--resolution 160]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
VERTEX = """
#version 330
uniform mat4 mvp;
in vec3 pos;
out vec3 world;
void main() { world = pos; gl_Position = mvp * vec4(pos, 1.0); }
"""
FRAGMENT = """
#version 330
in vec3 world;
out vec4 color;
void main() {
    vec3 n = normalize(cross(dFdx(world), dFdy(world)));
    vec3 light = normalize(vec3(0.55, 0.75, 0.36));
    float lit = 0.25 + 0.75 * max(dot(n, light), 0.0);
    color = vec4(pow(vec3(0.86, 0.80, 0.70) * lit, vec3(1.0 / 2.2)), 1.0);
}
"""


def look_at(eye, target, up=(0.0, 1.0, 0.0), fov=38.0, aspect=1.0, near=0.1, far=20.0) -> np.ndarray:
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    f = target - eye
    f /= np.linalg.norm(f)
    s = np.cross(f, up)
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = s, u, -f
    view[:3, 3] = -view[:3, :3] @ eye
    t = 1.0 / np.tan(np.radians(fov) / 2)
    proj = np.zeros((4, 4))
    proj[0, 0], proj[1, 1] = t / aspect, t
    proj[2, 2], proj[2, 3] = (far + near) / (near - far), 2 * far * near / (near - far)
    proj[3, 2] = -1.0
    return proj @ view


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default=str(ROOT / "spec/geometry_mesh.png"))
    ap.add_argument("--resolution", type=int, default=160)
    ap.add_argument("--size", type=int, default=560)
    args = ap.parse_args()
    import moderngl
    import trimesh
    from PIL import Image

    with tempfile.TemporaryDirectory() as tmp:
        stl = Path(tmp) / "pile.stl"
        subprocess.run([sys.executable, "-m", "sdflang", "mesh", str(ROOT / "examples/figures/rock_pile.sdf"),
                        "-o", str(stl), "--resolution", str(args.resolution), "--box=-1,-1,-1,1,1,1"], check=True)
        mesh = trimesh.load(stl, process=False)
    tri = mesh.vertices[mesh.faces].astype("f4").reshape(-1, 3)
    ctx = moderngl.create_standalone_context(backend="egl")
    prog = ctx.program(vertex_shader=VERTEX, fragment_shader=FRAGMENT)
    prog["mvp"].write(look_at((3.0, 2.1, 3.5), (0.0, -0.25, 0.0)).T.astype("f4").tobytes())
    vao = ctx.vertex_array(prog, [(ctx.buffer(tri.tobytes()), "3f", "pos")])
    samples = 4
    fbo = ctx.framebuffer(ctx.renderbuffer((args.size, args.size), samples=samples),
                          ctx.depth_renderbuffer((args.size, args.size), samples=samples))
    out = ctx.framebuffer(ctx.renderbuffer((args.size, args.size)))
    fbo.use()
    ctx.enable(moderngl.DEPTH_TEST)
    ctx.clear(0.93, 0.95, 0.98, 1.0)
    vao.render()
    ctx.copy_framebuffer(out, fbo)
    pixels = np.frombuffer(out.read(components=3), dtype=np.uint8).reshape(args.size, args.size, 3)[::-1]
    Image.fromarray(pixels).save(args.output, optimize=True)
    print(f"{args.output}: {len(mesh.faces)} triangles of examples/figures/rock_pile.sdf at {args.resolution}^3")
    return 0


if __name__ == "__main__":
    sys.exit(main())
