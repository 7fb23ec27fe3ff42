"""Python API in a few lines: make a 256-disk version of the paper's network, constrict, relax, analyse.

Run: .venv/bin/python examples/python_api.py
"""
import numpy as np

import agf_net
from agf_net.analysis import snapshot_metrics
from agf_net.network import ACTIVE
from agf_net.run import initial_network, run_protocol
from agf_net.scene import load_scene

scene = load_scene(overrides={"packing": {"n": 256}, "run": {"n_target": 40}})
net, info = initial_network(scene)                 # jammed packing -> bonded network, states
eq = agf_net.relax(net)                            # Newton + CHOLMOD to max|F| <= 1e-12
print(f"{info['n_disks']} disks, {info['n_bonds']} bonds, phi = {info['phi']:.4f}; "
      f"relaxed in {eq.iterations} iterations, max|F| = {eq.max_force:.1e}")

i = int(np.flatnonzero(eq.network.state == ACTIVE)[0])
one = agf_net.relax(agf_net.constrict(eq.network, [i], 0.6))
print(f"one constriction: {one.iterations} iterations, sigma changed by up to "
      f"{np.abs(agf_net.particle_stress(one.network) - agf_net.particle_stress(eq.network)).max():.3f} "
      "(over all disks)")

result = run_protocol(net, scene, keep_frames=True)
m = snapshot_metrics(result.final.network)
print(f"run: {result.stop_reason}, n = {result.final.n}, {m['n_components']} components, "
      f"mean constricted neighbours {m['mean_constricted_neighbors']:.2f}, percolates: {m['percolates']}")
