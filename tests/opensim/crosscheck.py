"""Cross-checks of sts-opt against OpenSim 4.6 (PyPI package `opensim`).

Usage: crosscheck.py MODEL.osim EXPECTED.json
EXPECTED holds our total mass and, for a list of poses, every muscle's MTU length and moment arms.
Exits non-zero, printing every mismatch, if OpenSim disagrees by more than the tolerance.
"""
import json
import sys

from require_opensim import opensim as osim

model_path, expected_path = sys.argv[1], sys.argv[2]
expected = json.load(open(expected_path))
tol = expected["tolerance_m"]
model = osim.Model(model_path)
state = model.initSystem()
problems = []
mass = model.getTotalMass(state)
if abs(mass - expected["total_mass"]) > 1e-9:
    problems.append(f"total mass {mass} vs ours {expected['total_mass']}")
coords = model.getCoordinateSet()
muscles = model.getMuscles()
worst = 0.0
checked = 0
for k, pose in enumerate(expected["poses"]):
    for name, value in pose["q"].items():
        coords.get(name).setValue(state, value, False)
    model.realizePosition(state)
    for mname, ours in pose["muscles"].items():
        m = muscles.get(mname)
        length = m.getLength(state)
        worst = max(worst, abs(length - ours["mtu_length"]))
        checked += 1
        if abs(length - ours["mtu_length"]) > tol:
            problems.append(f"pose {k} {mname}: MTU length {length} vs ours {ours['mtu_length']}")
        for dof, arm in ours["moment_arms"].items():
            r = m.computeMomentArm(state, coords.get(dof))
            worst = max(worst, abs(r - arm))
            checked += 1
            if abs(r - arm) > tol:
                problems.append(f"pose {k} {mname} about {dof}: moment arm {r} vs ours {arm}")
if "sto" in expected:
    table = osim.TimeSeriesTable(expected["sto"]["path"])
    labels = list(table.getColumnLabels())
    if labels != expected["sto"]["labels"]:
        problems.append(f"sto labels differ: {labels[:5]}... vs {expected['sto']['labels'][:5]}...")
    times = list(table.getIndependentColumn())
    if len(times) != len(expected["sto"]["times"]) or max(abs(a - b) for a, b in zip(times, expected["sto"]["times"])) > 1e-9:
        problems.append("sto times differ")
    col = table.getDependentColumn(expected["sto"]["check_column"])
    vals = [col[i] for i in range(col.size())]
    # Our writer keeps 11 significant digits.
    if any(abs(a - b) > 1e-9 * max(1.0, abs(b)) for a, b in zip(vals, expected["sto"]["check_values"])):
        problems.append("sto values differ")
print(json.dumps({"checked": checked, "worst_difference_m": worst, "problems": len(problems)}))
for p in problems[:50]:
    print(p, file=sys.stderr)
sys.exit(1 if problems else 0)
