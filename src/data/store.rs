//! The HDF5 play-data store (schema in `calvin_data/README.md`).
//!
//! A dataset is a folder: one `episode_NNNNN.h5` per continuous episode (frames, written to a
//! `.tmp` file and renamed when complete) and `dataset.h5` (episode table, train/validation split,
//! task annotations, evaluation pair index, attributes), written last, also atomically. A folder
//! without `dataset.h5` is an unfinished collection: it never reads as complete, and
//! `dtamp collect --resume` continues it from its complete episodes. Files use deflate so h5py and
//! h5dump read them without plugins.

use crate::sim::env::{ROBOT_OBS_DIM, SCENE_OBS_DIM};
use crate::sim::tasks::TASKS;
use hdf5::types::VarLenUnicode;
use ndarray::{Array2, ArrayView2, ArrayView4, s};
use std::path::{Path, PathBuf};

/// Bump when the layout changes; readers refuse other versions. Version 2: the teleoperator's skill
/// windows, the executed commands beside the action labels, the window-pair index and the scene id.
pub const SCHEMA_VERSION: u32 = 2;
pub const META_FILE: &str = "dataset.h5";
pub const FPS: u32 = 30;

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{file}: {message}")]
    Hdf5 { file: String, message: String },
    #[error("{file}: missing dataset `{name}`")]
    Missing { file: String, name: String },
    #[error(
        "{file}: schema version {got}, this build reads version {want}: the play data changed; re-collect the \
         dataset with `dtamp collect --out <new folder>` (or delete the folder and let `calvin-train` collect it)"
    )]
    Schema { file: String, got: u32, want: u32 },
    #[error("{dir}: no {META_FILE}: the collection is incomplete (continue it with `dtamp collect --resume`)")]
    Incomplete { dir: String },
    #[error("{file}: {message}")]
    Invalid { file: String, message: String },
    #[error("{file}: {source}")]
    Io { file: String, source: std::io::Error },
}

fn h5err(file: &Path) -> impl Fn(hdf5::Error) -> StoreError + '_ {
    move |e| StoreError::Hdf5 { file: file.display().to_string(), message: e.to_string() }
}

/// One recorded episode, in memory (what a collection worker produces).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EpisodeData {
    pub index: usize,
    pub seed: u64,
    pub static_size: u32,
    pub gripper_size: u32,
    /// L × H × W × 3, row-major, upright RGB.
    pub rgb_static: Vec<u8>,
    pub rgb_gripper: Vec<u8>,
    pub robot_obs: Vec<[f64; ROBOT_OBS_DIM]>,
    pub scene_obs: Vec<[f64; SCENE_OBS_DIM]>,
    /// Absolute actions: the measured TCP pose (xyz, CALVIN Euler) of the next frame + gripper.
    pub actions: Vec<[f64; 7]>,
    /// The relative action labels a learner imitates (`collect.action_label`).
    pub rel_actions: Vec<[f64; 7]>,
    /// The relative actions really sent to `Env::step` (what a replay re-executes).
    pub exec_actions: Vec<[f64; 7]>,
    /// L × S flat `SimState`s.
    pub sim_state: Vec<f64>,
    pub sim_state_len: usize,
    /// (first frame, last frame, task bit mask), frame indices local to the episode.
    pub annotations: Vec<(usize, usize, u64)>,
    /// Every teleoperator window (skill attempt, put-down, idle motion), in order.
    pub windows: Vec<Window>,
    /// Skills attempted in the episode.
    pub skills_attempted: usize,
}

impl EpisodeData {
    pub fn len(&self) -> usize {
        self.robot_obs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.robot_obs.is_empty()
    }
}

pub fn episode_file_name(index: usize) -> String {
    format!("episode_{index:05}.h5")
}

fn rows<const N: usize>(v: &[[f64; N]]) -> Array2<f64> {
    Array2::from_shape_vec((v.len(), N), v.iter().flatten().copied().collect()).expect("shape")
}

/// Writes an episode file atomically (`.tmp` + rename). `deflate` is the gzip level (1–9).
pub fn write_episode(dir: &Path, ep: &EpisodeData, deflate: u8) -> Result<PathBuf, StoreError> {
    let path = dir.join(episode_file_name(ep.index));
    let tmp = path.with_extension("h5.tmp");
    let e = h5err(&tmp);
    let l = ep.len();
    {
        let f = hdf5::File::create(&tmp).map_err(&e)?;
        let (hs, hg) = (ep.static_size as usize, ep.gripper_size as usize);
        let img_s = ArrayView4::from_shape((l, hs, hs, 3), &ep.rgb_static)
            .map_err(|x| StoreError::Invalid { file: tmp.display().to_string(), message: x.to_string() })?;
        let img_g = ArrayView4::from_shape((l, hg, hg, 3), &ep.rgb_gripper)
            .map_err(|x| StoreError::Invalid { file: tmp.display().to_string(), message: x.to_string() })?;
        f.new_dataset_builder()
            .with_data(img_s)
            .chunk((1, hs, hs, 3))
            .deflate(deflate)
            .create("rgb_static")
            .map_err(&e)?;
        f.new_dataset_builder()
            .with_data(img_g)
            .chunk((1, hg, hg, 3))
            .deflate(deflate)
            .create("rgb_gripper")
            .map_err(&e)?;
        let chunk_rows = l.clamp(1, 512);
        for (name, arr) in [
            ("robot_obs", rows(&ep.robot_obs)),
            ("scene_obs", rows(&ep.scene_obs)),
            ("actions", rows(&ep.actions)),
            ("rel_actions", rows(&ep.rel_actions)),
            ("exec_actions", rows(&ep.exec_actions)),
        ] {
            let c = arr.ncols();
            f.new_dataset_builder().with_data(&arr).chunk((chunk_rows, c)).deflate(deflate).create(name).map_err(&e)?;
        }
        let st = ArrayView2::from_shape((l, ep.sim_state_len), &ep.sim_state)
            .map_err(|x| StoreError::Invalid { file: tmp.display().to_string(), message: x.to_string() })?;
        f.new_dataset_builder()
            .with_data(st)
            .chunk((chunk_rows, ep.sim_state_len.max(1)))
            .deflate(deflate)
            .create("sim_state")
            .map_err(&e)?;
        let ann = Array2::from_shape_vec(
            (ep.annotations.len(), 3),
            ep.annotations.iter().flat_map(|&(a, b, t)| [a as i64, b as i64, t as i64]).collect(),
        )
        .expect("shape");
        f.new_dataset_builder().with_data(&ann).create("annotations").map_err(&e)?;
        f.new_dataset_builder().with_data(&windows_array(&ep.windows)).create("windows").map_err(&e)?;
        for (name, v) in [
            ("schema_version", SCHEMA_VERSION as u64),
            ("skills_attempted", ep.skills_attempted as u64),
            ("episode", ep.index as u64),
            ("seed", ep.seed),
            ("frames", l as u64),
            ("static_size", ep.static_size as u64),
            ("gripper_size", ep.gripper_size as u64),
            ("fps", FPS as u64),
        ] {
            f.new_attr::<u64>().create(name).map_err(&e)?.write_scalar(&v).map_err(&e)?;
        }
        f.flush().map_err(&e)?;
    }
    std::fs::rename(&tmp, &path).map_err(|source| StoreError::Io { file: path.display().to_string(), source })?;
    Ok(path)
}

/// Per-episode entry of the dataset table.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeEntry {
    pub index: usize,
    /// Global frame id of the first frame; frames are numbered across episodes in order.
    pub start: usize,
    pub len: usize,
    pub validation: bool,
}

/// One evaluation pair: global start and end frame, number of tasks, task mask.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pair {
    pub start: usize,
    pub end: usize,
    pub n_tasks: u32,
    pub tasks: u64,
}

/// What the teleoperator did in a window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WindowKind {
    /// An attempt at one CALVIN task (`Window::task`).
    Task,
    /// Putting a held block back on the table (part of play, not a CALVIN task).
    PutDown,
    /// Aimless motion between skills.
    Idle,
}

impl WindowKind {
    fn code(self) -> i64 {
        match self {
            WindowKind::Task => 0,
            WindowKind::PutDown => 1,
            WindowKind::Idle => 2,
        }
    }

    fn from_code(c: i64) -> Option<WindowKind> {
        match c {
            0 => Some(WindowKind::Task),
            1 => Some(WindowKind::PutDown),
            2 => Some(WindowKind::Idle),
            _ => None,
        }
    }
}

/// One teleoperator window: frames `start..end` (the state after its last action is frame `end`),
/// the task the operator set out to do (for `WindowKind::Task`) and the oracle's verdict between
/// frames `start` and `end` (task bit mask).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    pub start: usize,
    pub end: usize,
    pub kind: WindowKind,
    pub task: Option<usize>,
    pub done: u64,
}

impl Window {
    /// Whether the oracle confirmed the intended task.
    pub fn confirmed(&self) -> bool {
        self.kind == WindowKind::Task && self.task.is_some_and(|t| self.done >> t & 1 == 1)
    }

    /// The window with its frames shifted by `offset` (local → global ids).
    pub fn shifted(self, offset: usize) -> Window {
        Window { start: self.start + offset, end: self.end + offset, ..self }
    }
}

const WINDOW_COLS: usize = 5;

fn windows_array(w: &[Window]) -> Array2<i64> {
    Array2::from_shape_vec(
        (w.len(), WINDOW_COLS),
        w.iter()
            .flat_map(|w| [w.start as i64, w.end as i64, w.kind.code(), w.task.map_or(-1, |t| t as i64), w.done as i64])
            .collect(),
    )
    .expect("shape")
}

fn windows_from(v: &[i64], file: &Path) -> Result<Vec<Window>, StoreError> {
    v.chunks(WINDOW_COLS)
        .map(|r| {
            let kind = WindowKind::from_code(r[2]).ok_or_else(|| StoreError::Invalid {
                file: file.display().to_string(),
                message: format!("`windows`: unknown window kind {}", r[2]),
            })?;
            let task = (r[3] >= 0).then_some(r[3] as usize).filter(|&t| t < TASKS.len());
            Ok(Window { start: r[0] as usize, end: r[1] as usize, kind, task, done: r[4] as u64 })
        })
        .collect()
}

/// The identity of the scene compiled into this build (FNV-1a of its MJCF): a dataset's states only
/// mean something in the scene they were recorded in.
pub fn scene_id() -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in crate::sim::scene::SCENE_XML.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// The contents of `dataset.h5`.
#[derive(Debug, Clone, PartialEq)]
pub struct Meta {
    pub episodes: Vec<EpisodeEntry>,
    /// (global start, global end, task mask) for every completed-task window.
    pub annotations: Vec<(usize, usize, u64)>,
    /// Every teleoperator window of every episode, global frame ids.
    pub windows: Vec<Window>,
    /// The reference protocol's pairs: from every start frame (`eval.protocol = "reference"`).
    pub pairs: Vec<Pair>,
    /// The primary protocol's pairs: one per (skill window, n) (`eval.protocol = "windows"`).
    pub window_pairs: Vec<Pair>,
    /// `scene_id()` of the build that collected the dataset.
    pub scene_id: String,
    pub static_size: u32,
    pub gripper_size: u32,
    pub sim_state_len: usize,
    pub seed: u64,
    /// The generating configuration (TOML).
    pub config: String,
    /// Max episode length for a pair with n = 1, 2, 3 tasks (documented pair-length limits).
    pub pair_max_len: [usize; 3],
}

impl Meta {
    pub fn frames(&self) -> usize {
        self.episodes.iter().map(|e| e.len).sum()
    }
}

fn write_vu(f: &hdf5::File, name: &str, s: &str, e: &dyn Fn(hdf5::Error) -> StoreError) -> Result<(), StoreError> {
    let v: VarLenUnicode =
        s.parse().map_err(|_| StoreError::Invalid { file: name.into(), message: "bad string".into() })?;
    f.new_attr::<VarLenUnicode>().create(name).map_err(e)?.write_scalar(&v).map_err(e)
}

/// Writes `dataset.h5` atomically; its presence marks the dataset complete.
pub fn write_meta(dir: &Path, m: &Meta) -> Result<(), StoreError> {
    let path = dir.join(META_FILE);
    let tmp = path.with_extension("h5.tmp");
    let e = h5err(&tmp);
    {
        let f = hdf5::File::create(&tmp).map_err(&e)?;
        let ep = Array2::from_shape_vec(
            (m.episodes.len(), 4),
            m.episodes
                .iter()
                .flat_map(|x| [x.index as i64, x.start as i64, (x.start + x.len) as i64 - 1, x.validation as i64])
                .collect(),
        )
        .expect("shape");
        f.new_dataset_builder().with_data(&ep).create("episodes").map_err(&e)?;
        let ann = Array2::from_shape_vec(
            (m.annotations.len(), 3),
            m.annotations.iter().flat_map(|&(a, b, t)| [a as i64, b as i64, t as i64]).collect(),
        )
        .expect("shape");
        f.new_dataset_builder().with_data(&ann).create("annotations").map_err(&e)?;
        let pairs = pairs_array(&m.pairs);
        let prow = m.pairs.len().clamp(1, 4096);
        f.new_dataset_builder().with_data(&pairs).chunk((prow, 4)).deflate(4).create("pairs").map_err(&e)?;
        f.new_dataset_builder().with_data(&pairs_array(&m.window_pairs)).create("window_pairs").map_err(&e)?;
        f.new_dataset_builder().with_data(&windows_array(&m.windows)).create("windows").map_err(&e)?;
        for (name, v) in [
            ("schema_version", SCHEMA_VERSION as u64),
            ("static_size", m.static_size as u64),
            ("gripper_size", m.gripper_size as u64),
            ("fps", FPS as u64),
            ("seed", m.seed),
            ("sim_state_len", m.sim_state_len as u64),
            ("frames", m.frames() as u64),
            ("pair_max_len_1", m.pair_max_len[0] as u64),
            ("pair_max_len_2", m.pair_max_len[1] as u64),
            ("pair_max_len_3", m.pair_max_len[2] as u64),
        ] {
            f.new_attr::<u64>().create(name).map_err(&e)?.write_scalar(&v).map_err(&e)?;
        }
        write_vu(&f, "config", &m.config, &e)?;
        write_vu(&f, "scene_id", &m.scene_id, &e)?;
        let names: Vec<&str> = TASKS.iter().map(|t| t.name).collect();
        write_vu(&f, "task_names", &names.join(","), &e)?;
        f.flush().map_err(&e)?;
    }
    std::fs::rename(&tmp, &path).map_err(|source| StoreError::Io { file: path.display().to_string(), source })
}

fn pairs_array(p: &[Pair]) -> Array2<i64> {
    Array2::from_shape_vec(
        (p.len(), 4),
        p.iter().flat_map(|p| [p.start as i64, p.end as i64, p.n_tasks as i64, p.tasks as i64]).collect(),
    )
    .expect("shape")
}

fn pairs_from(v: &[i64]) -> Vec<Pair> {
    v.chunks(4)
        .map(|r| Pair { start: r[0] as usize, end: r[1] as usize, n_tasks: r[2] as u32, tasks: r[3] as u64 })
        .collect()
}

fn attr_string(f: &hdf5::File, name: &str, file: &Path) -> Result<String, StoreError> {
    f.attr(name)
        .and_then(|a| a.read_scalar::<VarLenUnicode>())
        .map(|v| v.as_str().to_string())
        .map_err(|_| StoreError::Missing { file: file.display().to_string(), name: format!("attribute {name}") })
}

fn attr_u64(loc: &hdf5::Location, name: &str, file: &Path) -> Result<u64, StoreError> {
    loc.attr(name)
        .and_then(|a| a.read_scalar::<u64>())
        .map_err(|_| StoreError::Missing { file: file.display().to_string(), name: format!("attribute {name}") })
}

fn check_schema(loc: &hdf5::Location, file: &Path) -> Result<(), StoreError> {
    let got = attr_u64(loc, "schema_version", file)? as u32;
    if got != SCHEMA_VERSION {
        return Err(StoreError::Schema { file: file.display().to_string(), got, want: SCHEMA_VERSION });
    }
    Ok(())
}

fn dataset(f: &hdf5::File, name: &str, file: &Path) -> Result<hdf5::Dataset, StoreError> {
    f.dataset(name).map_err(|_| StoreError::Missing { file: file.display().to_string(), name: name.into() })
}

fn read_i64_2d(f: &hdf5::File, name: &str, file: &Path, cols: usize) -> Result<Vec<i64>, StoreError> {
    let d = dataset(f, name, file)?;
    let shape = d.shape();
    if shape.len() != 2 || (shape[0] > 0 && shape[1] != cols) {
        return Err(StoreError::Invalid {
            file: file.display().to_string(),
            message: format!("`{name}` has shape {shape:?}"),
        });
    }
    d.read_raw::<i64>().map_err(h5err(file))
}

pub fn read_meta(dir: &Path) -> Result<Meta, StoreError> {
    let path = dir.join(META_FILE);
    if !path.exists() {
        return Err(StoreError::Incomplete { dir: dir.display().to_string() });
    }
    let f = hdf5::File::open(&path).map_err(h5err(&path))?;
    check_schema(&f, &path)?;
    let ep = read_i64_2d(&f, "episodes", &path, 4)?;
    let episodes = ep
        .chunks(4)
        .map(|r| EpisodeEntry {
            index: r[0] as usize,
            start: r[1] as usize,
            len: (r[2] - r[1] + 1) as usize,
            validation: r[3] != 0,
        })
        .collect();
    let ann = read_i64_2d(&f, "annotations", &path, 3)?;
    let annotations = ann.chunks(3).map(|r| (r[0] as usize, r[1] as usize, r[2] as u64)).collect();
    let pairs = pairs_from(&read_i64_2d(&f, "pairs", &path, 4)?);
    let window_pairs = pairs_from(&read_i64_2d(&f, "window_pairs", &path, 4)?);
    let windows = windows_from(&read_i64_2d(&f, "windows", &path, WINDOW_COLS)?, &path)?;
    let config = attr_string(&f, "config", &path)?;
    Ok(Meta {
        episodes,
        annotations,
        windows,
        pairs,
        window_pairs,
        scene_id: attr_string(&f, "scene_id", &path)?,
        static_size: attr_u64(&f, "static_size", &path)? as u32,
        gripper_size: attr_u64(&f, "gripper_size", &path)? as u32,
        sim_state_len: attr_u64(&f, "sim_state_len", &path)? as usize,
        seed: attr_u64(&f, "seed", &path)?,
        config,
        pair_max_len: [
            attr_u64(&f, "pair_max_len_1", &path)? as usize,
            attr_u64(&f, "pair_max_len_2", &path)? as usize,
            attr_u64(&f, "pair_max_len_3", &path)? as usize,
        ],
    })
}

/// Refuses non-finite values among `rows` (row-major, `cols` wide) of dataset `name` read from
/// frame `first` of the episode file `path`, naming the file, dataset, frame and column.
fn all_finite(path: &Path, name: &str, first: usize, cols: usize, rows: &[f64]) -> Result<(), StoreError> {
    match rows.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(StoreError::Invalid {
            file: path.display().to_string(),
            message: format!(
                "`{name}` frame {} column {} is {} (re-collect this episode)",
                first + i / cols.max(1),
                i % cols.max(1),
                rows[i]
            ),
        }),
        None => Ok(()),
    }
}

/// Reads a whole episode file back (validating schema, sizes and every dataset).
pub fn read_episode(dir: &Path, index: usize) -> Result<EpisodeData, StoreError> {
    read_episode_with(dir, index, true)
}

/// [`read_episode`], reading the camera images only when `images` is set (left empty otherwise:
/// a state-observation run needs none of the episode's ≈ 25 MB of pixels).
pub fn read_episode_with(dir: &Path, index: usize, images: bool) -> Result<EpisodeData, StoreError> {
    let path = dir.join(episode_file_name(index));
    let e = h5err(&path);
    let f = hdf5::File::open(&path).map_err(&e)?;
    check_schema(&f, &path)?;
    let l = attr_u64(&f, "frames", &path)? as usize;
    let read_rows = |name: &str, cols: usize| -> Result<Vec<f64>, StoreError> {
        let d = dataset(&f, name, &path)?;
        if d.shape() != [l, cols] {
            return Err(StoreError::Invalid {
                file: path.display().to_string(),
                message: format!("`{name}` has shape {:?}, expected [{l}, {cols}]", d.shape()),
            });
        }
        let v = d.read_raw::<f64>().map_err(h5err(&path))?;
        // Non-finite values would poison the normaliser and every network that reads them.
        all_finite(&path, name, 0, cols, &v)?;
        Ok(v)
    };
    let to_arr = |v: Vec<f64>, n: usize| -> Vec<Vec<f64>> { v.chunks(n).map(|c| c.to_vec()).collect() };
    let ro = to_arr(read_rows("robot_obs", ROBOT_OBS_DIM)?, ROBOT_OBS_DIM);
    let so = to_arr(read_rows("scene_obs", SCENE_OBS_DIM)?, SCENE_OBS_DIM);
    let ac = to_arr(read_rows("actions", 7)?, 7);
    let ra = to_arr(read_rows("rel_actions", 7)?, 7);
    let xa = to_arr(read_rows("exec_actions", 7)?, 7);
    let st = dataset(&f, "sim_state", &path)?;
    let sim_state_len = st.shape().get(1).copied().unwrap_or(0);
    let static_size = attr_u64(&f, "static_size", &path)? as u32;
    let gripper_size = attr_u64(&f, "gripper_size", &path)? as u32;
    let rs = dataset(&f, "rgb_static", &path)?;
    let rg = dataset(&f, "rgb_gripper", &path)?;
    let (ss, gs) = (static_size as usize, gripper_size as usize);
    if rs.shape() != [l, ss, ss, 3] || rg.shape() != [l, gs, gs, 3] {
        return Err(StoreError::Invalid {
            file: path.display().to_string(),
            message: "image datasets have the wrong shape".into(),
        });
    }
    Ok(EpisodeData {
        index,
        seed: attr_u64(&f, "seed", &path)?,
        static_size,
        gripper_size,
        rgb_static: if images { rs.read_raw::<u8>().map_err(&e)? } else { Vec::new() },
        rgb_gripper: if images { rg.read_raw::<u8>().map_err(&e)? } else { Vec::new() },
        robot_obs: ro.iter().map(|r| r.as_slice().try_into().expect("15")).collect(),
        scene_obs: so.iter().map(|r| r.as_slice().try_into().expect("24")).collect(),
        actions: ac.iter().map(|r| r.as_slice().try_into().expect("7")).collect(),
        rel_actions: ra.iter().map(|r| r.as_slice().try_into().expect("7")).collect(),
        exec_actions: xa.iter().map(|r| r.as_slice().try_into().expect("7")).collect(),
        sim_state: st.read_raw::<f64>().map_err(&e)?,
        sim_state_len,
        annotations: read_i64_2d(&f, "annotations", &path, 3)?
            .chunks(3)
            .map(|r| (r[0] as usize, r[1] as usize, r[2] as u64))
            .collect(),
        windows: windows_from(&read_i64_2d(&f, "windows", &path, WINDOW_COLS)?, &path)?,
        skills_attempted: attr_u64(&f, "skills_attempted", &path)? as usize,
    })
}

/// Indices of the complete episode files in `dir` (sorted); leftover `.tmp` files are ignored.
pub fn complete_episodes(dir: &Path) -> Vec<usize> {
    let mut v: Vec<usize> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let n = e.file_name().to_string_lossy().to_string();
            n.strip_prefix("episode_")?.strip_suffix(".h5")?.parse().ok()
        })
        .collect();
    v.sort_unstable();
    v
}

/// Random access to a finished dataset: frames by global id, from the files or all in RAM.
pub struct Dataset {
    pub dir: PathBuf,
    pub meta: Meta,
    files: Vec<hdf5::File>,
    ram: Option<Vec<EpisodeData>>,
}

/// The low-dimensional part of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameLow {
    pub robot_obs: [f64; ROBOT_OBS_DIM],
    pub scene_obs: [f64; SCENE_OBS_DIM],
    pub rel_action: [f64; 7],
    pub exec_action: [f64; 7],
    pub sim_state: Vec<f64>,
}

impl Dataset {
    /// Opens a finished dataset (errors name the file: incomplete collection, corrupt or truncated
    /// file, missing dataset, schema mismatch).
    pub fn open(dir: &Path) -> Result<Dataset, StoreError> {
        let meta = read_meta(dir)?;
        let mut files = Vec::with_capacity(meta.episodes.len());
        for ep in &meta.episodes {
            let path = dir.join(episode_file_name(ep.index));
            let f = hdf5::File::open(&path).map_err(h5err(&path))?;
            check_schema(&f, &path)?;
            for name in [
                "rgb_static",
                "rgb_gripper",
                "robot_obs",
                "scene_obs",
                "actions",
                "rel_actions",
                "exec_actions",
                "sim_state",
            ] {
                dataset(&f, name, &path)?;
            }
            let frames = attr_u64(&f, "frames", &path)? as usize;
            if frames != ep.len {
                return Err(StoreError::Invalid {
                    file: path.display().to_string(),
                    message: format!("holds {frames} frames, {META_FILE} says {}", ep.len),
                });
            }
            files.push(f);
        }
        Ok(Dataset { dir: dir.to_path_buf(), meta, files, ram: None })
    }

    /// Loads every episode into memory (fast random access for training).
    pub fn load_all(&mut self) -> Result<(), StoreError> {
        let mut eps = Vec::with_capacity(self.meta.episodes.len());
        for e in &self.meta.episodes {
            eps.push(read_episode(&self.dir, e.index)?);
        }
        self.ram = Some(eps);
        Ok(())
    }

    pub fn frames(&self) -> usize {
        self.meta.frames()
    }

    /// (position in the episode table, local frame index) of a global frame id.
    pub fn locate(&self, global: usize) -> Option<(usize, usize)> {
        let k = self.meta.episodes.partition_point(|e| e.start + e.len <= global);
        let e = self.meta.episodes.get(k)?;
        (global >= e.start).then(|| (k, global - e.start))
    }

    /// Copies the static image of a frame into `out` (H × W × 3).
    pub fn static_image(&self, global: usize, out: &mut [u8]) -> Result<(), StoreError> {
        self.image(global, "rgb_static", self.meta.static_size as usize, out)
    }

    pub fn gripper_image(&self, global: usize, out: &mut [u8]) -> Result<(), StoreError> {
        self.image(global, "rgb_gripper", self.meta.gripper_size as usize, out)
    }

    fn image(&self, global: usize, name: &str, size: usize, out: &mut [u8]) -> Result<(), StoreError> {
        let (k, i) = self.locate(global).ok_or_else(|| self.out_of_range(global))?;
        let n = size * size * 3;
        if out.len() != n {
            return Err(StoreError::Invalid {
                file: self.dir.display().to_string(),
                message: format!("`{name}` frames are {size} px ({n} bytes), the buffer holds {} bytes", out.len()),
            });
        }
        if let Some(ram) = &self.ram {
            let src = if name == "rgb_static" { &ram[k].rgb_static } else { &ram[k].rgb_gripper };
            out.copy_from_slice(&src[i * n..(i + 1) * n]);
            return Ok(());
        }
        let path = self.dir.join(episode_file_name(self.meta.episodes[k].index));
        let d = dataset(&self.files[k], name, &path)?;
        let a = d.read_slice::<u8, _, ndarray::Ix4>(s![i..i + 1, .., .., ..]).map_err(h5err(&path))?;
        out.copy_from_slice(a.as_slice().ok_or_else(|| StoreError::Invalid {
            file: path.display().to_string(),
            message: "non-contiguous image".into(),
        })?);
        Ok(())
    }

    /// The low-dimensional data of one frame.
    pub fn low(&self, global: usize) -> Result<FrameLow, StoreError> {
        let (k, i) = self.locate(global).ok_or_else(|| self.out_of_range(global))?;
        if let Some(ram) = &self.ram {
            let e = &ram[k];
            let sl = e.sim_state_len;
            return Ok(FrameLow {
                robot_obs: e.robot_obs[i],
                scene_obs: e.scene_obs[i],
                rel_action: e.rel_actions[i],
                exec_action: e.exec_actions[i],
                sim_state: e.sim_state[i * sl..(i + 1) * sl].to_vec(),
            });
        }
        let path = self.dir.join(episode_file_name(self.meta.episodes[k].index));
        let f = &self.files[k];
        let row = |name: &str| -> Result<Vec<f64>, StoreError> {
            let d = dataset(f, name, &path)?;
            let a = d.read_slice::<f64, _, ndarray::Ix2>(s![i..i + 1, ..]).map_err(h5err(&path))?;
            let v: Vec<f64> = a.iter().copied().collect();
            all_finite(&path, name, i, v.len(), &v)?;
            Ok(v)
        };
        Ok(FrameLow {
            robot_obs: row("robot_obs")?.try_into().map_err(|_| self.bad(&path, "robot_obs"))?,
            scene_obs: row("scene_obs")?.try_into().map_err(|_| self.bad(&path, "scene_obs"))?,
            rel_action: row("rel_actions")?.try_into().map_err(|_| self.bad(&path, "rel_actions"))?,
            exec_action: row("exec_actions")?.try_into().map_err(|_| self.bad(&path, "exec_actions"))?,
            sim_state: row("sim_state")?,
        })
    }

    /// Refuses non-finite low-dimensional values (observations, actions, simulator states) in the
    /// episodes that hold any of `frames`, naming the file, dataset, frame and column: checked when an
    /// evaluation starts, before it writes anything.
    pub fn check_finite(&self, frames: impl IntoIterator<Item = usize>) -> Result<(), StoreError> {
        let mut episodes: Vec<usize> = frames.into_iter().filter_map(|f| self.locate(f).map(|(k, _)| k)).collect();
        episodes.sort_unstable();
        episodes.dedup();
        for k in episodes {
            let path = self.dir.join(episode_file_name(self.meta.episodes[k].index));
            for name in ["robot_obs", "scene_obs", "rel_actions", "exec_actions", "sim_state"] {
                let d = dataset(&self.files[k], name, &path)?;
                let cols = d.shape().get(1).copied().unwrap_or(1);
                all_finite(&path, name, 0, cols, &d.read_raw::<f64>().map_err(h5err(&path))?)?;
            }
        }
        Ok(())
    }

    /// The recorded relative action labels of frames `start..end`, which must lie in one episode
    /// (one read instead of one per frame).
    pub fn rel_actions(&self, start: usize, end: usize) -> Result<Vec<[f64; 7]>, StoreError> {
        self.action_rows("rel_actions", start, end)
    }

    /// The relative actions really executed at frames `start..end` (one episode): replaying them
    /// from `sim_state[start]` reproduces the recording bit for bit.
    pub fn exec_actions(&self, start: usize, end: usize) -> Result<Vec<[f64; 7]>, StoreError> {
        self.action_rows("exec_actions", start, end)
    }

    fn action_rows(&self, name: &str, start: usize, end: usize) -> Result<Vec<[f64; 7]>, StoreError> {
        let (k, i) = self.locate(start).ok_or_else(|| self.out_of_range(start))?;
        let n = end.saturating_sub(start);
        if i + n > self.meta.episodes[k].len {
            return Err(self.out_of_range(end - 1));
        }
        if let Some(ram) = &self.ram {
            let rows = if name == "rel_actions" { &ram[k].rel_actions } else { &ram[k].exec_actions };
            return Ok(rows[i..i + n].to_vec());
        }
        let path = self.dir.join(episode_file_name(self.meta.episodes[k].index));
        let d = dataset(&self.files[k], name, &path)?;
        let a = d.read_slice::<f64, _, ndarray::Ix2>(s![i..i + n, ..]).map_err(h5err(&path))?;
        if a.ncols() != 7 {
            return Err(self.bad(&path, name));
        }
        all_finite(&path, name, i, 7, &a.iter().copied().collect::<Vec<_>>())?;
        Ok(a.rows().into_iter().map(|r| std::array::from_fn(|c| r[c])).collect())
    }

    fn bad(&self, path: &Path, name: &str) -> StoreError {
        StoreError::Invalid { file: path.display().to_string(), message: format!("`{name}` has the wrong width") }
    }

    fn out_of_range(&self, global: usize) -> StoreError {
        StoreError::Invalid {
            file: self.dir.display().to_string(),
            message: format!("frame {global} out of range (dataset has {} frames)", self.frames()),
        }
    }
}
