//! Parameter sweeps: `name=START:STOP:STEP` ranges expanded into a grid of locked values, each
//! point re-optimised from the same initial guess, or, chained, from its neighbour's best;
//! results tabulated and plotted.

/// One swept parameter and its values.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepAxis {
    /// Parameter name.
    pub name: String,
    /// Values, START to STOP inclusive in steps of STEP.
    pub values: Vec<f64>,
}

/// Parses `name=START:STOP:STEP`; rejects a zero or negative step, start > stop and non-numbers.
pub fn parse_axis(arg: &str) -> Result<SweepAxis, String> {
    let (name, range) = arg
        .split_once('=')
        .ok_or_else(|| format!("`{arg}`: expected NAME=START:STOP:STEP"))?;
    let parts: Vec<&str> = range.split(':').collect();
    if parts.len() != 3 {
        return Err(format!(
            "`{arg}`: expected NAME=START:STOP:STEP, found {} fields after `=`",
            parts.len()
        ));
    }
    let num = |s: &str| {
        s.trim()
            .parse::<f64>()
            .map_err(|_| format!("`{arg}`: `{s}` is not a number"))
    };
    let (start, stop, step) = (num(parts[0])?, num(parts[1])?, num(parts[2])?);
    if !(start.is_finite() && stop.is_finite() && step.is_finite()) {
        return Err(format!("`{arg}`: values must be finite"));
    }
    if step <= 0.0 {
        return Err(format!("`{arg}`: the step must be positive, found {step}"));
    }
    if start > stop {
        return Err(format!(
            "`{arg}`: start {start} is greater than stop {stop}"
        ));
    }
    let n = ((stop - start) / step + 1e-9).floor() as usize + 1;
    if n > 10_000 {
        return Err(format!("`{arg}`: {n} points is too many"));
    }
    let decimals = match (decimals(parts[0]), decimals(parts[2])) {
        (Some(a), Some(b)) => Some(a.max(b)),
        _ => None,
    };
    Ok(SweepAxis {
        name: name.trim().to_string(),
        values: (0..n)
            .map(|i| round_to(start + i as f64 * step, decimals))
            .collect(),
    })
}

/// Digits after the decimal point as written (`0.1432` → 4), or `None` for a number in
/// exponent notation, whose value is then left as computed.
fn decimals(written: &str) -> Option<i32> {
    let written = written.trim();
    if written.contains(['e', 'E']) {
        return None;
    }
    Some(written.split_once('.').map_or(0, |(_, f)| f.len() as i32))
}

/// `v` rounded to `decimals` places, so that a grid point is the number a user would write
/// (0.3, not 0.1 + 2 × 0.1 = 0.30000000000000004): the same double as parsing it.
fn round_to(v: f64, decimals: Option<i32>) -> f64 {
    match decimals {
        Some(d) if d <= 15 => {
            let scale = 10f64.powi(d);
            (v * scale).round() / scale
        }
        _ => v,
    }
}

/// The cartesian product of the axes' values, first axis slowest.
pub fn grid(axes: &[SweepAxis]) -> Vec<Vec<f64>> {
    let mut points = vec![Vec::new()];
    for a in axes {
        points = points
            .iter()
            .flat_map(|p| a.values.iter().map(move |&v| [p.clone(), vec![v]].concat()))
            .collect();
    }
    points
}

/// The order a chained sweep of one axis runs its `values` (ascending) in, from an initial guess
/// at `start`: the indices of the values at or above `start`, upward, and those below it,
/// downward. Each chain's first point starts from the initial guess and every later one from
/// the best of the point before it, so no point is more than one step from where it starts
/// and the two chains can run side by side.
pub fn chains(values: &[f64], start: f64) -> [Vec<usize>; 2] {
    let up = (0..values.len()).filter(|&k| values[k] >= start).collect();
    let down = (0..values.len())
        .rev()
        .filter(|&k| values[k] < start)
        .collect();
    [up, down]
}
