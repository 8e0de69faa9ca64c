//! Trajectories and their files: OpenSim `.sto` (methods §8) and CSV, written atomically
//! (temporary file, then rename), and a reader for both (excitation inputs, tests).

use crate::model::Model;
use crate::sim::SimState;
use std::fmt::Write as _;
use std::io;
use std::path::Path;

/// A table of time series: one label per column (the first is `time`), one row per frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Table {
    /// Column labels.
    pub labels: Vec<String>,
    /// Rows of values.
    pub rows: Vec<Vec<f64>>,
}

impl Table {
    /// Index of a column by label.
    pub fn column(&self, label: &str) -> Option<usize> {
        self.labels.iter().position(|l| l == label)
    }

    /// All values of a column.
    pub fn series(&self, label: &str) -> Option<Vec<f64>> {
        let c = self.column(label)?;
        Some(self.rows.iter().map(|r| r[c]).collect())
    }
}

/// Columns recorded per contact group, `<group>_<column>`: force (N), centre of pressure (m) and
/// moment about it (Nm), in the order [`record_row`] writes them.
pub const CONTACT_COLUMNS: [&str; 9] = [
    "force_x", "force_y", "force_z", "cop_x", "cop_y", "cop_z", "torque_x", "torque_y", "torque_z",
];

/// Column recorded per contact group after [`CONTACT_COLUMNS`], `<group>_chair_force_y`: the
/// vertical force (N) of `force_y` that the chair applies, so that a foot's ground load can be
/// told from a foot resting on or striking the chair.
pub const CHAIR_FORCE_COLUMN: &str = "chair_force_y";

/// Column labels of a trajectory of `model`, in the order [`record_row`] writes them:
/// time, DoF values (rad, m), DoF speeds, centre of mass, body COM positions and orientations,
/// per-muscle state, contact forces, centres of pressure, moments and the chair's vertical
/// part, limit, actuator and passive torques.
pub fn trajectory_labels(model: &Model) -> Vec<String> {
    let mut l = vec!["time".to_string()];
    l.extend(model.dofs.iter().map(|d| d.name.clone()));
    l.extend(model.dofs.iter().map(|d| format!("{}_speed", d.name)));
    for axis in ["x", "y", "z"] {
        l.push(format!("com_{axis}"));
    }
    for axis in ["x", "y", "z"] {
        l.push(format!("com_v{axis}"));
    }
    for b in &model.bodies {
        for c in ["x", "y", "z", "qw", "qx", "qy", "qz"] {
            l.push(format!("{}_{c}", b.name));
        }
    }
    for m in &model.muscles {
        for c in [
            "excitation",
            "activation",
            "fiber_length",
            "fiber_velocity",
            "mtu_length",
            "force",
        ] {
            l.push(format!("{}.{c}", m.name));
        }
    }
    for g in &model.contact_groups {
        for c in CONTACT_COLUMNS {
            l.push(format!("{g}_{c}"));
        }
        l.push(format!("{g}_{CHAIR_FORCE_COLUMN}"));
    }
    l.extend(
        model
            .dofs
            .iter()
            .map(|d| format!("{}.limit_torque", d.name)),
    );
    l.extend(
        model
            .actuators
            .iter()
            .map(|a| format!("{}.actuator_torque", model.dofs[a.dof].name)),
    );
    l.extend(
        model
            .passive_joints
            .iter()
            .map(|p| format!("{}.passive_torque", model.dofs[p.dof].name)),
    );
    l
}

/// Appends one frame of `state` to `row` in the order of [`trajectory_labels`].
pub fn record_row(state: &SimState, row: &mut Vec<f64>) {
    row.clear();
    row.push(state.time);
    row.extend(&state.q);
    row.extend(&state.qdot);
    row.extend(state.com.iter());
    row.extend(state.com_velocity.iter());
    for p in &state.body_poses {
        let q = p.rotation.quaternion();
        row.extend(p.translation.vector.iter());
        row.extend([q.w, q.i, q.j, q.k]);
    }
    for m in &state.muscles {
        row.extend([
            m.excitation,
            m.activation,
            m.fibre_length,
            m.fibre_velocity,
            m.mtu_length,
            m.force,
        ]);
    }
    for c in &state.contacts {
        row.extend(c.force.iter());
        row.extend(c.cop.iter());
        row.extend(c.torque.iter());
        row.push(c.chair_force.y);
    }
    row.extend(&state.limit_torques);
    row.extend(&state.actuator_torques);
    row.extend(&state.passive_torques);
}

/// Whether `name` is one plain path component: not empty, not `.` or `..`, no separator (a run,
/// sweep or scenario name, which becomes a folder under the results root).
pub fn is_one_component(name: &str) -> bool {
    !name.is_empty() && name != "." && name != ".." && !name.contains(['/', '\\', '\0'])
}

/// Largest input file read (bytes): a model, scenario, parameter file, table or checkpoint is far
/// smaller, and a device or a mistaken path (`/dev/zero`) must not fill the memory.
pub const MAX_INPUT_BYTES: u64 = 64 * 1024 * 1024;

/// Reads a text input file: a regular file of at most [`MAX_INPUT_BYTES`]; a larger one, a device
/// or a pipe is refused unread (one that grows while read, after that much).
pub fn read_input(path: &Path) -> io::Result<String> {
    use std::io::Read;
    // Checked before opening: opening a FIFO would wait for a writer.
    let metadata = std::fs::metadata(path)?;
    let kind = metadata.file_type();
    if kind.is_dir() {
        return Err(io::Error::other("is a folder, not a file"));
    }
    if !kind.is_file() {
        return Err(io::Error::other(
            "is not a regular file (a device or a pipe): refused as an input file",
        ));
    }
    if metadata.len() > MAX_INPUT_BYTES {
        return Err(too_large());
    }
    let file = std::fs::File::open(path)?;
    let mut text = String::new();
    file.take(MAX_INPUT_BYTES + 1).read_to_string(&mut text)?;
    // A file that grew while it was read.
    if text.len() as u64 > MAX_INPUT_BYTES {
        return Err(too_large());
    }
    Ok(text)
}

fn too_large() -> io::Error {
    io::Error::other(format!(
        "larger than {} MB: refused as an input file",
        MAX_INPUT_BYTES / (1024 * 1024)
    ))
}

/// Writes `contents` to `path` atomically: a temporary file beside it, then a rename.
pub fn write_atomic(path: &Path, contents: &[u8]) -> io::Result<()> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("out");
    let tmp = path.with_file_name(format!(".{name}.tmp{}", std::process::id()));
    std::fs::write(&tmp, contents)?;
    std::fs::rename(&tmp, path).inspect_err(|_| {
        let _ = std::fs::remove_file(&tmp);
    })
}

fn format_number(out: &mut String, v: f64) {
    if v == 0.0 {
        out.push('0');
    } else {
        let _ = write!(out, "{v:.10e}");
    }
}

/// The table as OpenSim `.sto` text (header, `endheader`, tab-separated labels and rows).
pub fn sto_string(table: &Table, name: &str, in_degrees: bool) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "{name}");
    let _ = writeln!(s, "version=1");
    let _ = writeln!(s, "nRows={}", table.rows.len());
    let _ = writeln!(s, "nColumns={}", table.labels.len());
    let _ = writeln!(s, "inDegrees={}", if in_degrees { "yes" } else { "no" });
    let _ = writeln!(s, "endheader");
    s.push_str(&table.labels.join("\t"));
    s.push('\n');
    for row in &table.rows {
        for (i, v) in row.iter().enumerate() {
            if i > 0 {
                s.push('\t');
            }
            format_number(&mut s, *v);
        }
        s.push('\n');
    }
    s
}

/// The table as CSV with a header line.
pub fn csv_string(table: &Table) -> String {
    let mut s = table.labels.join(",");
    s.push('\n');
    for row in &table.rows {
        for (i, v) in row.iter().enumerate() {
            if i > 0 {
                s.push(',');
            }
            format_number(&mut s, *v);
        }
        s.push('\n');
    }
    s
}

/// Problems reading a table file.
#[derive(Debug, thiserror::Error)]
pub enum TableError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: io::Error,
    },
    /// The contents are not a table.
    #[error("{path}:{line}: {message}")]
    Format {
        /// File.
        path: String,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        message: String,
    },
}

/// Reads an OpenSim `.sto`/`.mot` (header up to `endheader`, tab-separated) or CSV table.
pub fn read_table(path: &Path) -> Result<Table, TableError> {
    let p = path.display().to_string();
    let text = read_input(path).map_err(|source| TableError::Io {
        path: p.clone(),
        source,
    })?;
    parse_table(&text, &p)
}

/// Parses table text (see [`read_table`]); `path` is used in messages.
pub fn parse_table(text: &str, path: &str) -> Result<Table, TableError> {
    let lines: Vec<&str> = text.lines().collect();
    let start = lines
        .iter()
        .position(|l| l.trim() == "endheader")
        .map_or(0, |i| i + 1);
    let err = |line: usize, message: String| TableError::Format {
        path: path.to_string(),
        line,
        message,
    };
    let header = lines
        .get(start)
        .ok_or_else(|| err(start + 1, "missing column labels".into()))?;
    let sep = if header.contains('\t') { '\t' } else { ',' };
    let labels: Vec<String> = header.split(sep).map(|s| s.trim().to_string()).collect();
    if labels.first().map(String::as_str) != Some("time") {
        return Err(err(
            start + 1,
            format!("the first column must be `time`, found `{}`", labels[0]),
        ));
    }
    let mut rows = Vec::new();
    for (i, line) in lines.iter().enumerate().skip(start + 1) {
        if line.trim().is_empty() {
            continue;
        }
        let row: Result<Vec<f64>, _> = line.split(sep).map(|v| v.trim().parse::<f64>()).collect();
        let row = row.map_err(|e| err(i + 1, format!("not a number: {e}")))?;
        if row.len() != labels.len() {
            return Err(err(
                i + 1,
                format!("{} values for {} columns", row.len(), labels.len()),
            ));
        }
        if let Some(prev) = rows.last().map(|r: &Vec<f64>| r[0])
            && row[0] < prev
        {
            return Err(err(i + 1, "time must not decrease".into()));
        }
        rows.push(row);
    }
    if rows.is_empty() {
        return Err(err(lines.len(), "the table has no rows".into()));
    }
    Ok(Table { labels, rows })
}

/// The outcome of a recorded simulation run.
#[derive(Debug, Clone)]
pub struct Recording {
    /// Frames sampled every `interval` steps, first frame at t = 0.
    pub table: Table,
    /// Why the run stopped before `duration`, if it did.
    pub error: Option<crate::sim::SimError>,
}

/// Simulates for `duration` s, recording a frame every `interval` steps (and the last one).
pub fn record(
    sim: &mut crate::sim::Simulation,
    controller: &mut dyn crate::sim::Controller,
    duration: f64,
    interval: u64,
) -> Recording {
    let labels = trajectory_labels(sim.model());
    let steps = (duration / sim.model().time_step).round() as u64;
    let mut rows = Vec::with_capacity((steps / interval.max(1)) as usize + 2);
    let mut row = Vec::with_capacity(labels.len());
    record_row(sim.state(), &mut row);
    rows.push(row.clone());
    let mut error = None;
    for k in 1..=steps {
        if let Err(e) = sim.step(controller) {
            error = Some(e);
            break;
        }
        if k % interval.max(1) == 0 || k == steps {
            record_row(sim.state(), &mut row);
            rows.push(row.clone());
        }
    }
    Recording {
        table: Table { labels, rows },
        error,
    }
}
