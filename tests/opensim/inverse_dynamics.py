"""OpenSim 4.6 inverse dynamics against sts-opt's net joint moments.

Usage: inverse_dynamics.py MODEL.osim LOADS.xml FRAMES.json
MODEL is our exported model; its own forces (muscles, contacts, actuators, dampers) are switched
off so that OpenSim's inverse dynamics returns the whole internal generalised force. LOADS is an
ExternalLoads file with our contact forces. FRAMES holds, per frame, the time, coordinates q,
speeds u, accelerations udot (all in our DoF order) and our net moment per DoF (zero for the
pelvis: its six residuals must vanish). Prints the largest differences; exits 1 when one exceeds
the tolerance, 2 when OpenSim is missing.
"""
import json
import sys

from require_opensim import opensim as osim

model_path, loads_path, frames_path = sys.argv[1:4]
data = json.load(open(frames_path))
dofs = data["dofs"]
model = osim.Model(model_path)
forces = model.getForceSet()
for i in range(forces.getSize()):
    forces.get(i).set_appliesForce(False)
loads = osim.ExternalLoads(loads_path, True)  # reads its data file beside it
model.addModelComponent(loads)
state = model.initSystem()
coords = model.getCoordinateSet()
# The solver works in mobility order: find each coordinate's slot in the state's U vector.
nu = state.getNU()
mobility = {}
for name in dofs:
    for other in dofs:
        coords.get(other).setSpeedValue(state, 0.0)
    coords.get(name).setSpeedValue(state, 1.0)
    u = state.getU()
    mobility[name] = next(i for i in range(nu) if u.get(i) == 1.0)
translations = {c for c in dofs if coords.get(c).getMotionType() == 2}
solver = osim.InverseDynamicsSolver(model)
worst = {}
problems = []
for frame in data["frames"]:
    state.setTime(frame["time"])
    for name, q, u in zip(dofs, frame["q"], frame["u"]):
        coords.get(name).setValue(state, q, False)
        coords.get(name).setSpeedValue(state, u)
    model.realizeVelocity(state)
    udot = osim.Vector(nu, 0.0)
    for name, a in zip(dofs, frame["udot"]):
        udot.set(mobility[name], a)
    tau = solver.solve(state, udot)
    for name, ours in zip(dofs, frame["ours"]):
        theirs = tau.get(mobility[name])
        diff = abs(theirs - ours)
        tol = data["tolerance_translation_n"] if name in translations else data["tolerance_rotation_nm"]
        if diff > worst.get(name, (0.0,))[0]:
            worst[name] = (diff, frame["time"], theirs, ours)
        if diff > tol:
            problems.append(f"t = {frame['time']:.4f} s {name}: OpenSim {theirs:.4f}, ours {ours:.4f}")
print(f"{len(data['frames'])} frames; largest |OpenSim - ours| per DoF:")
for name in dofs:
    d, t, theirs, ours = worst.get(name, (0.0, 0.0, 0.0, 0.0))
    unit = "N" if name in translations else "Nm"
    print(f"  {name:18s} {d:10.5f} {unit} at {t:.4f} s (OpenSim {theirs:.3f}, ours {ours:.3f})")
if problems:
    print(f"{len(problems)} values beyond tolerance, first: " + "; ".join(problems[:10]))
    sys.exit(1)
