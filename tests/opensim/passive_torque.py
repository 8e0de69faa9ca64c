"""OpenSim 4.6's torque of sts-opt's exported prosthetic spring-dampers against ours.

Usage: passive_torque.py MODEL.osim EXPECTED.json
EXPECTED lists cases {"force": name, "coordinate": name, "q": rad, "qdot": rad/s, "torque": Nm}.
Exits non-zero, printing every mismatch beyond 1e-9 Nm (relative to 1 Nm), if OpenSim disagrees.
"""
import json
import sys

from require_opensim import opensim as osim

model_path, expected_path = sys.argv[1], sys.argv[2]
cases = json.load(open(expected_path))
model = osim.Model(model_path)
state = model.initSystem()
problems = []
for case in cases:
    force = osim.ExpressionBasedCoordinateForce.safeDownCast(
        model.getForceSet().get(case["force"]))
    coordinate = model.getCoordinateSet().get(case["coordinate"])
    coordinate.setValue(state, case["q"])
    coordinate.setSpeedValue(state, case["qdot"])
    model.realizeDynamics(state)
    torque = force.getForceMagnitude(state)
    if abs(torque - case["torque"]) > 1e-9 * max(1.0, abs(case["torque"])):
        problems.append(f"{case}: OpenSim gives {torque}")
    print(f"{case['force']} at q {case['q']}, qdot {case['qdot']}: {torque} Nm (ours {case['torque']})")
if problems:
    print("\n".join(problems), file=sys.stderr)
    sys.exit(1)
