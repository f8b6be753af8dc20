"""Smoke test run inside the image: `docker run --rm -i quadcascade:latest python - < docker/smoke_test.py`.

Checks what the co-simulation needs at run time: the imports, a working C toolchain, CasADi code
generation compiled with gcc and loaded back, CasADi's JIT, matplotlib without a display, and a
Zenoh session. Prints one line per check and "smoke test: ok" at the end; exits non-zero on failure.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def check(name: str, fn) -> None:
    t0 = time.perf_counter()
    detail = fn()
    print(f"ok   {name:<22} {time.perf_counter() - t0:6.2f} s  {detail or ''}", flush=True)


def imports() -> str:
    import casadi
    import cryptography  # noqa: F401 (`quadcascade secrets init`: the TLS certificates)
    import fmpy
    import matplotlib
    import numpy
    import pymavlink
    import zenoh  # noqa: F401

    return (
        f"casadi {casadi.__version__}, numpy {numpy.__version__}, fmpy {fmpy.__version__}, "
        f"matplotlib {matplotlib.__version__}, pymavlink {pymavlink.__version__}"
    )


def gcc() -> str:
    src = Path("hello.c")
    src.write_text('#include <stdio.h>\n#include <math.h>\nint main(void){printf("%.1f\\n", sqrt(4.0));return 0;}\n')
    subprocess.run(["gcc", "-O2", "-o", "hello", str(src), "-lm"], check=True)
    out = subprocess.run(["./hello"], check=True, capture_output=True, text=True).stdout.strip()
    assert out == "2.0", out
    return subprocess.run(["gcc", "--version"], capture_output=True, text=True).stdout.splitlines()[0]


def _f():
    import casadi as ca

    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u")
    return ca.Function("f", [x, u], [ca.vertcat(x[1], x[2], -x[0] + u * ca.sin(x[1]))])


def casadi_codegen() -> str:
    import casadi as ca
    import numpy as np

    f = _f()
    cg = ca.CodeGenerator("f_gen.c")
    cg.add(f)
    cg.add(f.jacobian())
    cg.generate()
    subprocess.run(["gcc", "-fPIC", "-shared", "-O2", "f_gen.c", "-o", "f_gen.so", "-lm"], check=True)
    g = ca.external("f", str(Path("f_gen.so").resolve()))
    x0, u0 = np.array([1.0, 2.0, 3.0]), 0.5
    assert np.allclose(np.array(g(x0, u0)), np.array(f(x0, u0)))
    return "generated C compiled with gcc and loaded via casadi.external"


def casadi_jit() -> str:
    import casadi as ca
    import numpy as np

    x = ca.MX.sym("x", 3)
    u = ca.MX.sym("u")
    f = _f()
    opts = {"jit": True, "compiler": "shell", "jit_options": {"compiler": "gcc", "flags": ["-O1"]}}
    fj = ca.Function("fj", [x, u], [f(x, u)], opts)
    x0 = np.array([0.1, 0.2, 0.3])
    assert np.allclose(np.array(fj(x0, 1.0)), np.array(f(x0, 1.0)))
    return "Function(jit=True, compiler='shell')"


def matplotlib_agg() -> str:
    import matplotlib
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    fig.savefig("plot.png")
    assert Path("plot.png").stat().st_size > 0
    return f"backend {matplotlib.get_backend()}"


def zenoh_session() -> str:
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    got: list[bytes] = []
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber("smoke/test", lambda s: got.append(s.payload.to_bytes()))
        session.put("smoke/test", b"hello")
        t_end = time.time() + 2.0
        while not got and time.time() < t_end:
            time.sleep(0.01)
        sub.undeclare()
    assert got == [b"hello"], got
    return "local put/subscribe"


def main() -> int:
    print(f"python {sys.version.split()[0]} as uid {os.getuid()}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        os.chdir(tmp)
        for name, fn in [
            ("imports", imports),
            ("gcc", gcc),
            ("casadi codegen+gcc", casadi_codegen),
            ("casadi jit", casadi_jit),
            ("matplotlib Agg", matplotlib_agg),
            ("zenoh", zenoh_session),
        ]:
            check(name, fn)
    print("smoke test: ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
