"""Write the notebooks from their cell sources (run: python notebooks/_build.py).

The notebooks are executed by the test suite (pytest --nbmake notebooks/), so they cannot rot.
"""

from pathlib import Path

import nbformat as nbf

HERE = Path(__file__).parent


def notebook(name: str, cells: list[tuple[str, str]]) -> None:
    nb = nbf.v4.new_notebook()
    nb.cells = [nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src)
                for kind, src in cells]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbf.write(nb, HERE / name)


TOUR = [
    ("md", """# hybridmpc: a tour of the library

This notebook models a PWA system that is *not* the backlash with the same API, solves its horizon
problem by MIQP (CVXPY + SCIP) and by enumeration of mode sequences, checks that they agree, looks
at the big-M constants the library computed, and runs a closed loop."""),
    ("code", """import numpy as np
import hybridmpc as hm
from hybridmpc.bounds import big_m
from hybridmpc.control import RecedingHorizonController
from hybridmpc.simulate import simulate
from hybridmpc.plotting import plot_outputs"""),
    ("md", """## A two-mode PWA system

Bemporad & Morari (1999), Example 4.1: `x+ = 0.8 R(±π/3) x + [0, 1] u`, the rotation turning one
way when `x1 ≥ 0` and the other way when `x1 ≤ 0`. Each mode is a `PWAMode(A, B, c, Ex, Eu, e)`:
affine dynamics `x+ = A x + B u + c` on the polyhedron `Ex x + Eu u ≤ e`."""),
    ("code", """def rot(a):
    return 0.8 * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])

B = np.array([0.0, 1.0])
modes = [
    hm.PWAMode(rot(np.pi / 3), B, np.zeros(2), [[-1.0, 0.0]], [0.0], [0.0], "x1 >= 0"),
    hm.PWAMode(rot(-np.pi / 3), B, np.zeros(2), [[1.0, 0.0]], [0.0], [0.0], "x1 <= 0"),
]
system = hm.PWASystem(modes)
problem = hm.HorizonProblem(system, horizon=4, Q=np.eye(2), R=0.1, rate_limit=1.0, input_bounds=(-1, 1))
problem"""),
    ("md", "## MIQP and enumeration agree"),
    ("code", """x0, u_prev = np.array([1.0, 0.5]), 0.0
by_enum = problem.solve(x0, u_prev, method="enumerate")
by_miqp = problem.solve(x0, u_prev, method="miqp")
for s in (by_enum, by_miqp):
    print(f"{s.method:9s} {s.solver:8s} cost={s.cost:.9f} modes={s.modes} inputs={np.round(s.inputs, 5)}")
print("relative difference:", abs(by_miqp.cost - by_enum.cost) / by_enum.cost)
print("QPs solved by enumeration:", by_enum.n_qp, "of", by_enum.n_sequences, "sequences")"""),
    ("md", """## The big-M constants

They are never silent constants: at each state the library bounds the inputs reachable within the
rate and magnitude limits and the states reached from them, and takes each constant from interval
bounds over those boxes. `BigM.to_frame()` lists them."""),
    ("code", """bm = big_m(problem, problem.theta(x0, u_prev))
frame = bm.to_frame()
frame.pivot_table(index=["mode", "kind"], columns="stage", values="M", aggfunc="max").round(3)"""),
    ("md", """For the backlash the bounds are much tighter: every backlash output lies in the band
`m(u − r) ≤ v ≤ m(u − l)`, and the plant is linear, so the state box follows by superposition."""),
    ("code", """paper = hm.examples.seron2005(5)
bmp = big_m(paper, paper.theta([0.0, 1.0, 1.0], 0.0))
bmp.to_frame().pivot_table(index=["mode", "kind"], columns="stage", values="M", aggfunc="max").round(3)"""),
    ("md", "## A closed loop of the two-mode system"),
    ("code", """frames = {}
for method in ("enumerate", "miqp"):
    ctrl = RecedingHorizonController(problem, method)
    frames[method] = simulate(system, ctrl, x0, u_prev, steps=15)
cost = {m: f.stage_cost.sum() for m, f in frames.items()}
print("closed-loop cost:", cost)
assert abs(cost["miqp"] - cost["enumerate"]) <= 1e-6 * cost["enumerate"]
frames["enumerate"][["k", "u", "x1", "x2", "stage_cost", "modes"]].head(8)"""),
    ("code", """import matplotlib.pyplot as plt
fig, ax = plt.subplots(figsize=(6, 3))
f = frames["enumerate"]
ax.plot(f.k, f.x1, ".-", label="x1"); ax.plot(f.k, f.x2, ".-", label="x2"); ax.step(f.k, f.u, where="post", label="u")
ax.axhline(0, color="0.7", lw=0.8); ax.legend(); ax.set_xlabel("step k");"""),
    ("md", """## An input saturation is a PWA system too

`hybridmpc.examples.saturated_input` puts `v = sat(u)` in front of the Section 4 plant: three
modes, the same machinery."""),
    ("code", """sat = hm.examples.saturated_input(horizon=4)
s1 = sat.solve([1.0, 1.0], 0.0, method="enumerate")
s2 = sat.solve([1.0, 1.0], 0.0, method="miqp")
print(s1.cost, s2.cost, s1.modes)"""),
]

if __name__ == "__main__":
    notebook("03_library_tour.ipynb", TOUR)
