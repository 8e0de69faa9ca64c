"""Side-by-side speed: 1 s of forward simulation of the same model with the same constant
excitations in OpenSim 4.6 (Manager, default integrator) and in sts-opt (`sts-opt bench`-like
run through `sts-opt simulate`), both on one core (run the script under `taskset -c 0`), timed in one run.

Usage: python3 benches/opensim_forward.py [MODEL.ron] [EXCITATION]
Needs `pip install opensim` and a release build (`cargo build --release`).
"""
import json
import os
import subprocess
import sys
import tempfile
import time

import opensim as osim

model_ron = sys.argv[1] if len(sys.argv) > 1 else "scenarios/models/baseline.ron"
excitation = float(sys.argv[2]) if len(sys.argv) > 2 else 0.05
binary = "target/release/sts-opt"
tmp = tempfile.mkdtemp()
osim_path = os.path.join(tmp, "model.osim")
subprocess.run([binary, "export-osim", model_ron, "--out", osim_path], check=True, capture_output=True)

# sts-opt: 1 s from the settled seated pose, every muscle at the constant excitation.
t0 = time.perf_counter()
subprocess.run([binary, "simulate", model_ron, "--duration", "1", "--excitation", str(excitation), "--out", tmp], check=True, capture_output=True)
ours = time.perf_counter() - t0

# OpenSim: the exported model, the same constant excitations, 1 s from its default (initial) pose.
model = osim.Model(osim_path)
controller = osim.PrescribedController()
for i in range(model.getMuscles().getSize()):
    m = model.getMuscles().get(i)
    controller.addActuator(m)
    controller.prescribeControlForActuator(m.getName(), osim.Constant(excitation))
model.addController(controller)
state = model.initSystem()
model.equilibrateMuscles(state)
manager = osim.Manager(model)
manager.setIntegratorAccuracy(1e-3)
state.setTime(0)
manager.initialize(state)
t0 = time.perf_counter()
manager.integrate(1.0)
theirs = time.perf_counter() - t0
print(json.dumps({"model": model_ron, "excitation": excitation, "sts_opt_s": ours, "opensim_s": theirs, "ratio_opensim_over_sts_opt": theirs / ours}))
