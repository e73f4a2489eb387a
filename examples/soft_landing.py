"""A new system from scratch in Python: a block dropped onto a soft floor, landed with a thruster.

States: height z (m) and velocity v; input: thrust u >= 0 (N); one contact: the floor, a
spring of stiffness k, gap y = z + λ/k >= 0.  Run:  python examples/soft_landing.py
"""
import numpy as np

import sdlcs

m, k, grav, dt, N = 1.0, 500.0, 9.81, 0.05, 16
system = sdlcs.SDLCS.from_continuous(
    Ac=[[0, 1], [0, 0]], Bc=[[0], [1 / m]], Cc=[[0], [1 / m]], gc=[0, -grav],  # m v' = u + λ − m g
    D=[[1, 0]], E=[[0]], F=[[1 / k]], h=[0], dt=dt,                              # y = z + λ/k
    W=np.diag([1e-8, 1e-6]), std_F=[[1e-6]], std_h=[1e-5],
    name="soft landing", state_names=["height", "velocity"], input_names=["thrust"], contact_names=["floor"])
share = 1 / (4 * (N + 1))
task = sdlcs.Task(
    N=N, x0=[0.3, 0.0], Q=np.zeros((2, 2)), R=[[1e-3]], eps=1e-3, M=100, lambda_u=30, u_min=0, u_max=30,
    psi_model="param", constraints=[
        sdlcs.ChanceConstraint([0, 1], lo=-0.5, steps=range(N + 1), share=share, name="impact speed"),
        sdlcs.ChanceConstraint([1, 0], lo=-0.05, steps=range(N + 1), share=share, name="floor squeeze"),
        sdlcs.ChanceConstraint([1, 0], hi=0.01, steps=range(N - 3, N + 1), share=1 / 16, name="landed"),
    ])

plan = sdlcs.solve(system, task, delta=0.1)
ev = sdlcs.evaluate(plan, samples=2000, keep_trajectories=True)
print(plan)
print(ev)
sdlcs.plot(plan, ev, dt=dt).savefig("soft_landing.png", dpi=120)
print("wrote soft_landing.png")
