"""Check that headless OpenGL works: EGL first, then OSMesa; name the missing system package.

Run as ``python -m synth.glcheck``. Each platform is tried in a fresh subprocess, because PyOpenGL
fixes its platform at import time. Prints the platform that works (exit 0) or what to install (exit 1).
"""

from __future__ import annotations

import os
import subprocess
import sys

_PROBE = """
import numpy as np, pyrender, trimesh
r = pyrender.OffscreenRenderer(16, 16)
s = pyrender.Scene()
s.add(pyrender.Mesh.from_trimesh(trimesh.creation.box((0.1, 0.1, 0.1))), pose=np.eye(4))
cam = np.eye(4); cam[2, 3] = 0.5
s.add(pyrender.IntrinsicsCamera(20, 20, 8, 8), pose=cam)
_, d = r.render(s)
r.delete()
assert d.max() > 0, "rendered nothing"
print("ok")
"""

# What each platform needs on Debian/Ubuntu.
PACKAGES = {
    "egl": "libegl1 libegl-mesa0 libgl1-mesa-dri libgl1",
    "osmesa": "libosmesa6",
}


def probe(platform: str) -> tuple[bool, str]:
    """Try rendering one frame with ``PYOPENGL_PLATFORM=platform``; ``(ok, error text)``."""
    env = dict(os.environ, PYOPENGL_PLATFORM=platform)
    p = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=120)
    ok = p.returncode == 0 and "ok" in p.stdout
    return ok, (p.stderr.strip().splitlines() or [""])[-1]


def main() -> int:
    errors = {}
    for platform in ("egl", "osmesa"):
        ok, err = probe(platform)
        if ok:
            print(f"headless OpenGL works: PYOPENGL_PLATFORM={platform}")
            return 0
        errors[platform] = err
    print("headless OpenGL does not work on this machine.", file=sys.stderr)
    for platform, err in errors.items():
        print(f"  {platform}: {err}", file=sys.stderr)
    print(
        "Install the system packages, e.g.\n"
        f"  apt-get install -y {PACKAGES['egl']}    (EGL, preferred)\n"
        f"  apt-get install -y {PACKAGES['osmesa']}    (OSMesa fallback; run with PYOPENGL_PLATFORM=osmesa)",
        file=sys.stderr,
    )
    return 1


if __name__ == "__main__":
    sys.exit(main())
