//! `runs/<run>/timing.json`: seconds per pipeline part over every segment of a run, rewritten
//! (atomically) after each part, so that neither a resume nor a crash loses the time already spent.
//!
//! The trained stages (LMP, DTAMP, planner) take their time from their metrics rows, which carry it
//! across segments ([`super::metrics::TIME_KEY`]); the other parts (loading or collecting the data,
//! skill labelling, evaluation) add this segment's seconds to what the file held when it began.

use crate::util::atomic_write;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// The parts of a run, in pipeline order (the discriminant indexes [`Timing::seconds`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    Data,
    Lmp,
    Labels,
    Dtamp,
    Planner,
    Eval,
}

impl Part {
    pub const ALL: [Part; 6] = [Part::Data, Part::Lmp, Part::Labels, Part::Dtamp, Part::Planner, Part::Eval];

    fn key(self) -> &'static str {
        match self {
            Part::Data => "data_s",
            Part::Lmp => "lmp_s",
            Part::Labels => "label_s",
            Part::Dtamp => "dtamp_s",
            Part::Planner => "planner_s",
            Part::Eval => "eval_s",
        }
    }
}

const WAIT_KEY: &str = "dtamp_wait_fraction";
const SEGMENTS_KEY: &str = "segments";

/// The run's timing record, open for this segment.
#[derive(Debug)]
pub struct Timing {
    path: PathBuf,
    /// Seconds per [`Part`] (pipeline order) over the segments so far.
    seconds: [f64; 6],
    /// The DTAMP stage's share of time waiting for batches, from the last segment that trained it.
    pub wait_fraction: f64,
    segments: u64,
}

impl Timing {
    /// Starts a segment: a resumed run continues the totals of its `timing.json` (when readable; a
    /// damaged one is reported and restarted), a fresh run starts from zero.
    pub fn open(run_dir: &Path, resume: bool) -> Timing {
        let path = crate::run::RunDir::new(run_dir).timing();
        let mut t = Timing { path, seconds: [0.0; 6], wait_fraction: 0.0, segments: 1 };
        if !resume || !t.path.exists() {
            return t;
        }
        match std::fs::read_to_string(&t.path).map_err(anyhow::Error::from).and_then(|s| Ok(serde_json::from_str(&s)?))
        {
            Ok(serde_json::Value::Object(v)) => {
                for (i, part) in Part::ALL.iter().enumerate() {
                    t.seconds[i] = v.get(part.key()).and_then(|x| x.as_f64()).unwrap_or(0.0);
                }
                t.wait_fraction = v.get(WAIT_KEY).and_then(|x| x.as_f64()).unwrap_or(0.0);
                t.segments = v.get(SEGMENTS_KEY).and_then(|x| x.as_u64()).unwrap_or(1) + 1;
            }
            other => eprintln!(
                "warning: {}: not a timing record ({}); this segment's times start from zero",
                t.path.display(),
                other.err().map_or("not an object".to_string(), |e| e.to_string())
            ),
        }
        t
    }

    /// Adds this segment's `secs` of `part` and rewrites the file.
    pub fn add(&mut self, part: Part, secs: f64) -> Result<()> {
        self.seconds[part as usize] += secs;
        self.write()
    }

    /// Sets the total of a trained stage (its metrics rows carry it across segments) and rewrites the file.
    pub fn set(&mut self, part: Part, total: f64) -> Result<()> {
        self.seconds[part as usize] = total;
        self.write()
    }

    /// Seconds per part, in pipeline order (data, LMP, labels, DTAMP, planner, evaluation).
    /// Seconds of `part` over every segment so far.
    pub fn seconds(&self, part: Part) -> f64 {
        self.seconds[part as usize]
    }

    fn write(&self) -> Result<()> {
        let mut m = serde_json::Map::new();
        for (part, s) in Part::ALL.iter().zip(self.seconds) {
            m.insert(part.key().into(), s.into());
        }
        m.insert(WAIT_KEY.into(), self.wait_fraction.into());
        m.insert(SEGMENTS_KEY.into(), self.segments.into());
        let text = serde_json::to_string_pretty(&serde_json::Value::Object(m))?;
        atomic_write(&self.path, text.as_bytes()).with_context(|| format!("writing {}", self.path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resumed_run_adds_to_the_recorded_times() {
        let dir = std::env::temp_dir().join(format!("dtamp-timing-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut t = Timing::open(&dir, false);
        t.add(Part::Data, 2.0).unwrap();
        t.set(Part::Dtamp, 100.0).unwrap();
        t.wait_fraction = 0.25;
        t.add(Part::Eval, 7.0).unwrap();
        // The next segment: data loaded again, the DTAMP stage's rows say 150 s in all, labels reused.
        let mut t = Timing::open(&dir, true);
        t.add(Part::Data, 3.0).unwrap();
        t.set(Part::Dtamp, 150.0).unwrap();
        t.add(Part::Labels, 0.5).unwrap();
        assert_eq!(Part::ALL.map(|p| t.seconds(p)), [5.0, 0.0, 0.5, 150.0, 0.0, 7.0]);
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(crate::run::RunDir::new(&dir).timing()).unwrap()).unwrap();
        assert_eq!((v["data_s"].as_f64(), v["segments"].as_u64()), (Some(5.0), Some(2)));
        assert_eq!(v[WAIT_KEY].as_f64(), Some(0.25), "kept from the segment that trained DTAMP");
        // A fresh run, or a damaged record, starts from zero.
        let fresh = Timing::open(&dir, false);
        assert_eq!(Part::ALL.map(|p| fresh.seconds(p)), [0.0; 6]);
        std::fs::write(crate::run::RunDir::new(&dir).timing(), "{ cut").unwrap();
        let damaged = Timing::open(&dir, true);
        assert_eq!(Part::ALL.map(|p| damaged.seconds(p)), [0.0; 6]);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
