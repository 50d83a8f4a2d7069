//! The import itself: two passes over every bag.
//!
//! 1. **Index** (nothing written yet): every file streamed once; its sha256; the topics and their
//!    types; each image message of the chosen topics checked (CDR, encoding, sizes, the compressed
//!    file's header) and its time kept; every command decoded. Then the checks that need the whole
//!    bag (topics present, one command topic) and the plan: the primary stream (camera, else depth,
//!    else labels) resampled by `--fps`, each kept image paired with the nearest command (and the
//!    nearest image of the other topics) within `--max-skew`.
//! 2. **Convert**: the files streamed again; the planned images decoded and resized in parallel,
//!    64 messages at a time (rayon), and the frames written in time order through
//!    `fil_formats::FrameWriter` (temporary file, renamed into place by `finish`; an error drops it).
//!
//! Columns a bag cannot supply: `throttle` 0 (no pedal is recorded; fil's training reads only
//! steering), `challenge` null, `style` `"ros2"`, `weather` `"unknown"`, `world_seed` 0,
//! `episode_index` the bag's position among the inputs, `frame_index` the primary image's index in
//! its topic, `timestamp_ns` its time, `scene_id` `"<bag name>-t<timestamp_ns>"`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use fil_formats::{Frame, FrameLabels, FrameMeta, FrameWriter, ImageSpec, Sensor};
use rayon::prelude::*;
use sha2::{Digest, Sha256};

use crate::bag::{self, Bag, Topics};
use crate::classes::ClassMap;
use crate::command::{self, Command, SkewStats, Steering};
use crate::error::{Result, Ros2Error};
use crate::image::{self, Problem, Role, Target};
use crate::msgs::{self, HeaderOnly, MsgType};

pub use crate::options::{
    BagSummary, CameraModel, Clock, ImportOptions, ImportSummary, FIL_MAX_STEER_DEG,
    FIL_WHEELBASE_M,
};

/// A topic's type as the bag declares it.
struct TopicType {
    ty: std::result::Result<MsgType, (String, String)>,
}

/// An image topic's messages: (time, index in topic), and the decoded type.
struct ImageStream {
    ty: MsgType,
    times: Vec<(u64, u64)>,
}

/// Pass 1's findings for one bag.
struct Scan {
    bag: Bag,
    files: Vec<(String, String)>,
    topics: Topics,
    images: BTreeMap<Role, ImageStream>,
    commands: BTreeMap<String, (MsgType, Vec<Command>)>,
    big_endian: u64,
}

/// One frame to write: its primary time and index, the message of each role, its labels.
struct Planned {
    t_ns: u64,
    frame_index: u64,
    parts: BTreeMap<Role, u64>,
    labels: Option<(f32, f32)>,
}

fn sensor_of(role: Role) -> Sensor {
    match role {
        Role::Camera => Sensor::Rgb,
        Role::Depth => Sensor::Depth,
        Role::Semantic => Sensor::Semantic,
    }
}

fn role_name(role: Role) -> &'static str {
    match role {
        Role::Camera => "camera",
        Role::Depth => "depth",
        Role::Semantic => "semantic",
    }
}

/// Where one message sits, for errors.
struct Place<'a> {
    path: &'a Path,
    topic: &'a str,
    index: u64,
    log_time: u64,
    offset: u64,
}

impl Place<'_> {
    fn bad(&self, detail: String) -> Ros2Error {
        Ros2Error::BadMessage {
            path: self.path.to_path_buf(),
            topic: self.topic.to_string(),
            index: self.index,
            log_time_ns: self.log_time,
            offset: self.offset,
            detail,
        }
    }

    fn problem(&self, p: Problem) -> Ros2Error {
        match p {
            Problem::Bad(d) => self.bad(d),
            Problem::Unsupported(what, supported) => Ros2Error::Unsupported {
                path: self.path.to_path_buf(),
                what: format!("{what} (topic {}, message {})", self.topic, self.index),
                supported,
            },
        }
    }
}

fn type_of(
    types: &mut BTreeMap<String, TopicType>,
    path: &Path,
    ch: &bag::ChannelInfo,
) -> Result<std::result::Result<MsgType, (String, String)>> {
    let ty = ch.msg_type();
    match types.get(&ch.topic) {
        Some(old) if old.ty != ty => Err(Ros2Error::Unsupported {
            path: path.to_path_buf(),
            what: format!("topic {} with two message types", ch.topic),
            supported: "one type per topic".into(),
        }),
        Some(_) => Ok(ty),
        None => {
            types.insert(ch.topic.clone(), TopicType { ty: ty.clone() });
            Ok(ty)
        }
    }
}

/// Pass 1 over one bag.
fn scan(o: &ImportOptions, bag: Bag, steering: Steering) -> Result<Scan> {
    let roles = o.roles();
    let mut s = Scan {
        bag,
        files: Vec::new(),
        topics: Topics::new(),
        images: BTreeMap::new(),
        commands: BTreeMap::new(),
        big_endian: 0,
    };
    let mut types: BTreeMap<String, TopicType> = BTreeMap::new();
    let mut seq: BTreeMap<String, u64> = BTreeMap::new();
    for path in s.bag.files.clone() {
        let mut sha = Sha256::new();
        bag::stream(&path, Some(&mut sha), |m| {
            let topic = &m.channel.topic;
            let entry = s
                .topics
                .entry(topic.clone())
                .or_insert_with(|| (m.channel.type_name.clone(), 0));
            entry.1 += 1;
            let n = seq.entry(topic.clone()).or_insert(0);
            let index = *n;
            *n += 1;
            let place = Place {
                path: &path,
                topic,
                index,
                log_time: m.log_time,
                offset: m.offset,
            };
            let role = roles.iter().find(|(_, t)| t == topic).map(|(r, _)| *r);
            let named_command = o.command_topic.as_deref() == Some(topic.as_str());
            let auto_command = !o.unlabeled && o.command_topic.is_none();
            if role.is_none() && !named_command && !auto_command {
                return Ok(());
            }
            let ty = type_of(&mut types, &path, m.channel)?;
            if let Some(role) = role {
                let ty = match ty {
                    Ok(t) if t.is_image() => t,
                    Ok(t) => {
                        return Err(Ros2Error::Unsupported {
                            path: path.clone(),
                            what: format!(
                                "{} {topic} of type {} (not an image)",
                                role.flag(),
                                t.name()
                            ),
                            supported: "sensor_msgs/msg/Image, sensor_msgs/msg/CompressedImage"
                                .into(),
                        })
                    }
                    Err((what, supported)) => {
                        return Err(Ros2Error::Unsupported {
                            path: path.clone(),
                            what,
                            supported,
                        })
                    }
                };
                image::check(ty, m.data, role).map_err(|p| place.problem(p))?;
                s.big_endian += u64::from(msgs::is_big_endian(m.data));
                let t = match o.clock {
                    Clock::Log => m.log_time,
                    Clock::Header => {
                        let h: HeaderOnly = msgs::decode(m.data).map_err(|d| place.bad(d))?;
                        match h.header.stamp.ns() {
                            0 => m.log_time,
                            t => t,
                        }
                    }
                };
                s.images
                    .entry(role)
                    .or_insert_with(|| ImageStream {
                        ty,
                        times: Vec::new(),
                    })
                    .times
                    .push((t, index));
                return Ok(());
            }
            let ty = match ty {
                Ok(t) if t.is_command() => t,
                Ok(t) if named_command => {
                    return Err(Ros2Error::Unsupported {
                        path: path.clone(),
                        what: format!("--command-topic {topic} of type {}", t.name()),
                        supported: "ackermann_msgs/msg/AckermannDriveStamped, ackermann_msgs/msg/AckermannDrive, geometry_msgs/msg/TwistStamped, geometry_msgs/msg/Twist".into(),
                    })
                }
                Err((what, supported)) if named_command => {
                    return Err(Ros2Error::Unsupported {
                        path: path.clone(),
                        what,
                        supported,
                    })
                }
                _ => return Ok(()),
            };
            let (steer, speed, stamp) =
                command::decode(ty, m.data, steering).map_err(|d| place.bad(d))?;
            s.big_endian += u64::from(msgs::is_big_endian(m.data));
            let t = match (o.clock, stamp) {
                (Clock::Header, Some(t)) if t > 0 => t,
                _ => m.log_time,
            };
            s.commands
                .entry(topic.clone())
                .or_insert_with(|| (ty, Vec::new()))
                .1
                .push(Command {
                    t_ns: t,
                    steering: steer,
                    speed,
                });
            Ok(())
        })?;
        s.files.push((
            path.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            sha.finalize().iter().map(|b| format!("{b:02x}")).collect(),
        ));
    }
    Ok(s)
}

/// The command topic of a scanned bag (named, or its only one); `None` when unlabelled.
fn command_topic(o: &ImportOptions, s: &Scan) -> Result<Option<String>> {
    if o.unlabeled {
        return Ok(None);
    }
    let missing = |detail: String| Ros2Error::MissingTopic {
        path: s.bag.path.clone(),
        detail,
        available: bag::topic_list(&s.topics),
    };
    if let Some(t) = &o.command_topic {
        if !s.commands.contains_key(t) {
            return Err(missing(format!("no messages on --command-topic {t}")));
        }
        return Ok(Some(t.clone()));
    }
    let found: Vec<&String> = s.commands.keys().collect();
    match found.as_slice() {
        [one] => Ok(Some((*one).clone())),
        [] => Err(missing(
            "no drive command topic (ackermann_msgs/msg/AckermannDrive[Stamped] or geometry_msgs/msg/Twist[Stamped]); name one with --command-topic, or import with --unlabeled".into(),
        )),
        many => Err(Ros2Error::Options(format!(
            "{}: several drive command topics ({}): name one with --command-topic",
            s.bag.path.display(),
            many.iter()
                .map(|t| format!("{t} ({})", s.commands[*t].0.name()))
                .collect::<Vec<_>>()
                .join(", ")
        ))),
    }
}

/// Plans one bag's frames; fills the counts of `sum`; the skews of the written frames.
fn plan(
    o: &ImportOptions,
    s: &mut Scan,
    sum: &mut BagSummary,
    skews: &mut Vec<u64>,
) -> Result<Vec<Planned>> {
    let roles = o.roles();
    for (role, topic) in &roles {
        if !s.images.contains_key(role) {
            return Err(Ros2Error::MissingTopic {
                path: s.bag.path.clone(),
                detail: format!("no messages on {} {topic}", role.flag()),
                available: bag::topic_list(&s.topics),
            });
        }
        sum.topics
            .insert(role_name(*role).to_string(), topic.to_string());
    }
    let cmd_topic = command_topic(o, s)?;
    let mut commands: Vec<Command> = Vec::new();
    if let Some(t) = &cmd_topic {
        let (ty, cmds) = &s.commands[t];
        sum.topics.insert("command".into(), t.clone());
        sum.command_type = Some(ty.name().to_string());
        commands = cmds.clone();
        commands.sort_by_key(|c| c.t_ns);
    }
    let cmd_times: Vec<u64> = commands.iter().map(|c| c.t_ns).collect();
    for st in s.images.values_mut() {
        st.times.sort_unstable();
    }
    let primary = roles[0].0;
    let prim = &s.images[&primary].times;
    sum.images = prim.len() as u64;
    let prim_times: Vec<u64> = prim.iter().map(|p| p.0).collect();
    let kept: Vec<usize> = match o.fps {
        Some(fps) => command::resample(&prim_times, fps),
        None => (0..prim.len()).collect(),
    };
    sum.resampled_out = (prim.len() - kept.len()) as u64;
    let secondary: Vec<(Role, Vec<u64>, Vec<u64>)> = roles[1..]
        .iter()
        .map(|(r, _)| {
            let t = &s.images[r].times;
            (
                *r,
                t.iter().map(|p| p.0).collect(),
                t.iter().map(|p| p.1).collect(),
            )
        })
        .collect();
    let mut frames = Vec::new();
    'frames: for &k in &kept {
        let (t, index) = prim[k];
        // (steering before clamping, speed, skew)
        let mut label: Option<(f64, f64, u64)> = None;
        if cmd_topic.is_some() {
            match command::nearest(&cmd_times, t) {
                Some((i, d)) if d <= o.max_skew_ns => match commands[i].steering {
                    Some(steer) => label = Some((steer, commands[i].speed, d)),
                    None => {
                        sum.stopped += 1;
                        continue 'frames;
                    }
                },
                _ => {
                    sum.unpaired += 1;
                    continue 'frames;
                }
            }
        }
        let mut parts = BTreeMap::from([(primary, index)]);
        for (role, times, seqs) in &secondary {
            match command::nearest(times, t) {
                Some((i, d)) if d <= o.max_skew_ns => {
                    parts.insert(*role, seqs[i]);
                }
                _ => {
                    sum.missing_secondary += 1;
                    continue 'frames;
                }
            }
        }
        let labels = label.map(|(steer, speed, d)| {
            skews.push(d);
            if steer.abs() > 1.0 {
                sum.clamped += 1;
            }
            (steer.clamp(-1.0, 1.0) as f32, speed as f32)
        });
        frames.push(Planned {
            t_ns: t,
            frame_index: index,
            parts,
            labels,
        });
    }
    sum.frames = frames.len() as u64;
    Ok(frames)
}

/// Messages decoded in parallel at a time.
const BATCH: usize = 64;

/// One message waiting to be decoded.
struct Job {
    role: Role,
    seq: u64,
    ty: MsgType,
    data: Vec<u8>,
    path: PathBuf,
    topic: String,
    log_time: u64,
    offset: u64,
}

/// Pass 2 over one bag: decodes the planned images and writes the frames in order.
#[allow(clippy::too_many_arguments)]
fn convert(
    o: &ImportOptions,
    s: &Scan,
    episode: u32,
    frames: &[Planned],
    classes: &ClassMap,
    writer: &mut FrameWriter,
    unmapped: &mut u64,
) -> Result<()> {
    let roles = o.roles();
    // Users of each needed message, by role and index in topic.
    let mut users: BTreeMap<(Role, u64), u32> = BTreeMap::new();
    for f in frames {
        for (r, q) in &f.parts {
            *users.entry((*r, *q)).or_insert(0) += 1;
        }
    }
    let mut ready: BTreeMap<(Role, u64), Arc<Vec<u8>>> = BTreeMap::new();
    let mut next = 0usize;
    let mut batch: Vec<Job> = Vec::new();
    let mut seq: BTreeMap<String, u64> = BTreeMap::new();
    let (h, w) = (o.height as usize, o.width as usize);

    let mut run_batch = |batch: &mut Vec<Job>,
                         ready: &mut BTreeMap<(Role, u64), Arc<Vec<u8>>>,
                         next: &mut usize,
                         users: &mut BTreeMap<(Role, u64), u32>,
                         writer: &mut FrameWriter|
     -> Result<()> {
        let jobs = std::mem::take(batch);
        let results: Vec<std::result::Result<image::Converted, Problem>> = jobs
            .par_iter()
            .map(|j| {
                image::convert(
                    j.ty,
                    &j.data,
                    Target {
                        height: h,
                        width: w,
                        role: j.role,
                        classes,
                    },
                )
            })
            .collect();
        for (j, r) in jobs.iter().zip(results) {
            let place = Place {
                path: &j.path,
                topic: &j.topic,
                index: j.seq,
                log_time: j.log_time,
                offset: j.offset,
            };
            let c = r.map_err(|p| place.problem(p))?;
            *unmapped += c.unmapped;
            ready.insert((j.role, j.seq), Arc::new(c.bytes));
        }
        while let Some(f) = frames.get(*next) {
            if !f.parts.iter().all(|(r, q)| ready.contains_key(&(*r, *q))) {
                break;
            }
            let mut images = BTreeMap::new();
            for (r, q) in &f.parts {
                images.insert(sensor_of(*r), ready[&(*r, *q)].as_ref().clone());
                let left = users.get_mut(&(*r, *q)).map(|u| {
                    *u -= 1;
                    *u
                });
                if left == Some(0) {
                    ready.remove(&(*r, *q));
                }
            }
            let frame = Frame {
                meta: FrameMeta {
                    scene_id: format!("{}-t{}", s.bag.name, f.t_ns),
                    episode_index: episode,
                    frame_index: f.frame_index.min(u64::from(u32::MAX)) as u32,
                    timestamp_ns: f.t_ns,
                    style: "ros2".into(),
                    world_seed: 0,
                    weather: "unknown".into(),
                },
                labels: f.labels.map(|(steering, speed)| FrameLabels {
                    steering,
                    throttle: 0.0,
                    speed,
                    challenge: None,
                }),
                images,
            };
            writer.push(&frame)?;
            *next += 1;
        }
        Ok(())
    };

    for path in &s.bag.files {
        bag::stream(path, None, |m| {
            let topic = &m.channel.topic;
            let n = seq.entry(topic.clone()).or_insert(0);
            let index = *n;
            *n += 1;
            let Some((role, _)) = roles.iter().find(|(_, t)| t == topic) else {
                return Ok(());
            };
            if !users.contains_key(&(*role, index)) {
                return Ok(());
            }
            batch.push(Job {
                role: *role,
                seq: index,
                ty: s.images[role].ty,
                data: m.data.to_vec(),
                path: path.clone(),
                topic: topic.clone(),
                log_time: m.log_time,
                offset: m.offset,
            });
            if batch.len() >= BATCH {
                run_batch(&mut batch, &mut ready, &mut next, &mut users, writer)?;
            }
            Ok(())
        })?;
    }
    run_batch(&mut batch, &mut ready, &mut next, &mut users, writer)?;
    if next != frames.len() {
        return Err(Ros2Error::Corrupt {
            path: s.bag.path.clone(),
            offset: 0,
            detail: format!(
                "the bag changed while it was read: {} of {} planned frames found on the second pass",
                next,
                frames.len()
            ),
        });
    }
    Ok(())
}

/// Imports the bags into one frame dataset (see the crate docs). Nothing is written unless the
/// whole import succeeds.
pub fn import(o: &ImportOptions) -> Result<ImportSummary> {
    o.check()?;
    fil_formats::check_writable(&o.output)?;
    let classes = match &o.classes {
        Some(p) => ClassMap::load(p)?,
        None => ClassMap::default(),
    };
    let steering = Steering {
        max_steer_rad: o.max_steer_deg.to_radians(),
        wheelbase_m: o.wheelbase_m,
    };
    let roles = o.roles();
    let mut scans = Vec::new();
    for p in &o.bags {
        let bag = Bag::open(p)?;
        scans.push(scan(o, bag, steering)?);
    }
    let mut plans = Vec::new();
    let mut sums = Vec::new();
    let mut skews = Vec::new();
    for (i, s) in scans.iter_mut().enumerate() {
        let mut sum = BagSummary {
            name: s.bag.name.clone(),
            episode: i as u32,
            files: s.files.clone(),
            big_endian_messages: s.big_endian,
            ..BagSummary::default()
        };
        plans.push(plan(o, s, &mut sum, &mut skews)?);
        sums.push(sum);
    }
    let total = |f: fn(&BagSummary) -> u64| sums.iter().map(f).sum::<u64>();
    let frames = total(|b| b.frames);
    let primary = role_name(roles[0].0).to_string();
    if frames == 0 {
        return Err(Ros2Error::NoFrames(format!(
            "{} {primary} images: {} left out by --fps, {} with no command within --max-skew, {} at standstill, {} without a depth/label image within --max-skew",
            total(|b| b.images),
            total(|b| b.resampled_out),
            total(|b| b.unpaired),
            total(|b| b.stopped),
            total(|b| b.missing_secondary)
        )));
    }
    let command_skew = SkewStats::of(&skews);
    let specs: Vec<ImageSpec> = roles
        .iter()
        .map(|(r, _)| ImageSpec::new(sensor_of(*r), o.height, o.width))
        .collect();
    let sensors: Vec<String> = roles
        .iter()
        .map(|(r, _)| sensor_of(*r).name().to_string())
        .collect();
    let mut provenance = serde_json::json!({
        "tool": concat!("fil ", env!("CARGO_PKG_VERSION")),
        "source": "ros2",
        "bags": sums.iter().map(|b| serde_json::json!({
            "name": b.name,
            "episode": b.episode,
            "files": b.files.iter().map(|(n, h)| serde_json::json!({"name": n, "sha256": h})).collect::<Vec<_>>(),
            "topics": b.topics,
            "command_type": b.command_type,
            "images": b.images,
            "frames": b.frames,
            "resampled_out": b.resampled_out,
            "unpaired": b.unpaired,
            "stopped": b.stopped,
            "missing_secondary": b.missing_secondary,
            "clamped": b.clamped,
        })).collect::<Vec<_>>(),
        "options": {
            "size": format!("{}x{}", o.height, o.width),
            "fps": o.fps,
            "max_skew_ms": o.max_skew_ns as f64 / 1e6,
            "max_steer_deg": o.max_steer_deg,
            "wheelbase_m": o.wheelbase_m,
            "clock": o.clock,
            "unlabeled": o.unlabeled,
            "throttle": "0 (not recorded)",
        },
        "command_skew": command_skew,
        "seed": o.seed,
    });
    if o.semantic_topic.is_some() {
        provenance["classes"] = classes.to_json();
    }
    // The camera model train-local reads for depth (fil-sim's CameraConfig keys).
    provenance["camera"] = serde_json::json!({
        "height": o.height,
        "width": o.width,
        "hfov_deg": o.camera.hfov_deg,
        "horizon": o.camera.horizon,
        "mount_height": o.camera.mount_height,
        "far_m": o.camera.far_m,
    });
    let mut writer = FrameWriter::create(&o.output, specs, !o.unlabeled, provenance)?;
    let mut unmapped = 0u64;
    for (i, (s, frames)) in scans.iter().zip(&plans).enumerate() {
        convert(o, s, i as u32, frames, &classes, &mut writer, &mut unmapped)?;
    }
    let info = writer.finish()?;
    Ok(ImportSummary {
        primary,
        sensors,
        frames,
        images: total(|b| b.images),
        resampled_out: total(|b| b.resampled_out),
        unpaired: total(|b| b.unpaired),
        stopped: total(|b| b.stopped),
        missing_secondary: total(|b| b.missing_secondary),
        clamped: total(|b| b.clamped),
        unmapped_label_pixels: unmapped,
        command_skew,
        content_hash: info.content_hash,
        output: o.output.clone(),
        size: (o.height, o.width),
        bags: sums,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{self, write_bag};
    use fil_formats::FrameReader;

    const MS: u64 = 1_000_000;

    /// A 2x4 rgb8 image whose red is `v`.
    fn rgb(t: u64, v: u8) -> (u64, Vec<u8>) {
        let px: Vec<u8> = (0..8).flat_map(|_| [v, 10, 20]).collect();
        (t, synthetic::image(t, 2, 4, "rgb8", &px, false))
    }

    /// A 10 Hz camera of 20 frames, Ackermann at 25 Hz (every other one big-endian) with no
    /// command between 800 and 1200 ms, and a 16UC1 depth at 5 Hz.
    fn drive_bag(path: &Path) {
        let cam: Vec<(u64, Vec<u8>)> = (0..20).map(|i| rgb(i * 100 * MS, i as u8)).collect();
        let cmds: Vec<(u64, Vec<u8>)> = (0..50)
            .map(|i| i * 40 * MS)
            .filter(|t| !(800 * MS..1200 * MS).contains(t))
            .map(|t| {
                let angle = if t >= 1600 * MS { 1.0 } else { 0.2 };
                (
                    t,
                    synthetic::ackermann(t, angle, -2.0, (t / (40 * MS)) % 2 == 1),
                )
            })
            .collect();
        let depth: Vec<(u64, Vec<u8>)> = (0..10)
            .map(|i| {
                let t = i * 200 * MS;
                let mm: Vec<u8> = (0..8u16).flat_map(|k| (1000 * k).to_le_bytes()).collect();
                (t, synthetic::image(t, 2, 4, "16UC1", &mm, false))
            })
            .collect();
        write_bag(
            path,
            &[
                ("/cam", "sensor_msgs/msg/Image", cam),
                (
                    "/ackermann",
                    "ackermann_msgs/msg/AckermannDriveStamped",
                    cmds,
                ),
                ("/depth", "sensor_msgs/msg/Image", depth),
            ],
        );
    }

    fn options(dir: &Path, bag: &Path) -> ImportOptions {
        let mut o = ImportOptions::new(vec![bag.to_path_buf()], dir.join("out.parquet"));
        o.image_topic = Some("/cam".into());
        o.height = 2;
        o.width = 4;
        o.max_steer_deg = 0.5f64.to_degrees();
        o
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_bag_becomes_a_labelled_dataset() {
        let dir = tempfile::tempdir().unwrap();
        let bag = dir.path().join("drive.mcap");
        drive_bag(&bag);
        let o = options(dir.path(), &bag);
        let sum = import(&o).unwrap();
        // Frames at 900..1100 ms have no command within 50 ms (none between 760 and 1200 ms).
        assert_eq!(sum.images, 20);
        assert_eq!(sum.unpaired, 3, "{sum:?}");
        assert_eq!(sum.frames, 17);
        // steering_angle 1.0 rad over 0.5 rad: clamped, from 1600 ms on.
        assert_eq!(sum.clamped, 4);
        assert!(sum.bags[0].big_endian_messages > 0);
        let skew = sum.command_skew.unwrap();
        assert_eq!((skew.median_ms, skew.max_ms), (20.0, 40.0), "{skew:?}");
        let r = FrameReader::open(&o.output).unwrap();
        r.verify().unwrap();
        let info = r.info();
        assert_eq!(info.rows, 17);
        assert_eq!(info.content_hash, sum.content_hash);
        assert_eq!(info.provenance["source"], "ros2");
        assert_eq!(
            info.provenance["bags"][0]["topics"]["command"],
            "/ackermann"
        );
        assert_eq!(info.provenance["bags"][0]["files"][0]["name"], "drive.mcap");
        let frames = r.read_all(&[Sensor::Rgb]).unwrap();
        let f0 = &frames[0];
        assert_eq!(f0.meta.scene_id, "drive-t0");
        assert_eq!(
            (f0.meta.style.as_str(), f0.meta.weather.as_str()),
            ("ros2", "unknown")
        );
        let l0 = f0.labels.as_ref().unwrap();
        assert!((l0.steering - 0.4).abs() < 1e-6, "{l0:?}");
        assert_eq!((l0.speed, l0.throttle), (2.0, 0.0));
        assert_eq!(&f0.images[&Sensor::Rgb][..3], &[0, 10, 20]);
        let last = frames.last().unwrap();
        assert_eq!(last.labels.as_ref().unwrap().steering, 1.0);
        assert_eq!(last.meta.frame_index, 19);
        // Same inputs, same bytes.
        let first = std::fs::read(&o.output).unwrap();
        std::fs::remove_file(&o.output).unwrap();
        import(&o).unwrap();
        assert_eq!(std::fs::read(&o.output).unwrap(), first);
    }

    #[test]
    fn depth_pairs_with_the_camera_and_fps_thins_it() {
        let dir = tempfile::tempdir().unwrap();
        let bag = dir.path().join("drive.mcap");
        drive_bag(&bag);
        let mut o = options(dir.path(), &bag);
        o.depth_topic = Some("/depth".into());
        o.fps = Some(5.0);
        let sum = import(&o).unwrap();
        // 5 fps keeps frames 0, 2, 4, ...: 10, of which one (1000 ms) falls in the command gap.
        assert_eq!(sum.resampled_out, 10);
        assert_eq!(sum.unpaired, 1);
        assert_eq!((sum.frames, sum.missing_secondary), (9, 0));
        let r = FrameReader::open(&o.output).unwrap();
        let frames = r.read_all(&[Sensor::Rgb, Sensor::Depth]).unwrap();
        let d = &frames[0].images[&Sensor::Depth];
        let first = f32::from_le_bytes([d[0], d[1], d[2], d[3]]);
        let second = f32::from_le_bytes([d[4], d[5], d[6], d[7]]);
        assert_eq!((first, second), (f32::INFINITY, 1.0));
        assert!(r.info().provenance["camera"]["hfov_deg"].is_number());
    }

    #[test]
    fn twist_commands_and_a_bag_folder() {
        let dir = tempfile::tempdir().unwrap();
        let folder = dir.path().join("run7");
        std::fs::create_dir(&folder).unwrap();
        for (k, name) in ["run7_0.mcap", "run7_1.mcap"].iter().enumerate() {
            let base = k as u64 * 1000 * MS;
            let cam: Vec<(u64, Vec<u8>)> = (0..10).map(|i| rgb(base + i * 100 * MS, 50)).collect();
            let cmd: Vec<(u64, Vec<u8>)> = (0..20)
                .map(|i| {
                    let v = if k == 1 && i >= 10 { 0.0 } else { 2.0 };
                    (base + i * 50 * MS, synthetic::twist(v, 0.5, k == 1))
                })
                .collect();
            write_bag(
                &folder.join(name),
                &[
                    ("/cam", "sensor_msgs/msg/Image", cam),
                    ("/cmd_vel", "geometry_msgs/msg/Twist", cmd),
                ],
            );
        }
        std::fs::write(
            folder.join("metadata.yaml"),
            "rosbag2_bagfile_information:\n  version: 8\n  storage_identifier: mcap\n  relative_file_paths:\n    - run7_0.mcap\n    - run7_1.mcap\n",
        )
        .unwrap();
        let mut o = options(dir.path(), &folder);
        o.wheelbase_m = 2.0;
        let sum = import(&o).unwrap();
        assert_eq!(sum.images, 20);
        // The second file's last half second is at standstill.
        assert_eq!(sum.stopped, 5);
        assert_eq!(sum.frames, 15);
        assert_eq!(sum.bags[0].name, "run7");
        assert_eq!(sum.bags[0].files.len(), 2);
        let r = FrameReader::open(&o.output).unwrap();
        let (meta, labels) = &r.read_meta().unwrap()[0];
        assert_eq!(meta.episode_index, 0);
        let want = (2.0f64 * 0.5 / 2.0).atan() / 0.5;
        assert!((f64::from(labels.as_ref().unwrap().steering) - want).abs() < 1e-6);
    }

    #[test]
    fn damaged_bags_are_refused_naming_the_file_and_leave_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let bag = dir.path().join("drive.mcap");
        drive_bag(&bag);
        let bytes = std::fs::read(&bag).unwrap();
        let before = names(dir.path());

        let cut = dir.path().join("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
        let e = import(&options(dir.path(), &cut)).unwrap_err();
        assert!(matches!(e, Ros2Error::Corrupt { .. }), "{e}");
        let text = e.to_string();
        assert!(
            text.contains("cut.mcap") && text.contains("byte offset") && text.contains("truncated"),
            "{text}"
        );

        // A flipped byte inside the first chunk's compressed data (after the magic, the header
        // record and the chunk's 40-odd header bytes) fails zstd or the chunk's CRC.
        let mut flipped = bytes.clone();
        let header_len = u64::from_le_bytes(bytes[9..17].try_into().unwrap()) as usize;
        let chunk = 17 + header_len;
        assert_eq!(bytes[chunk], 0x06, "the second record is a chunk");
        flipped[chunk + 9 + 60] ^= 0xff;
        let bad = dir.path().join("flipped.mcap");
        std::fs::write(&bad, &flipped).unwrap();
        let text = import(&options(dir.path(), &bad)).unwrap_err().to_string();
        assert!(
            text.contains("flipped.mcap") && text.contains("byte offset"),
            "{text}"
        );

        let sqlite = dir.path().join("old.mcap");
        std::fs::write(&sqlite, b"SQLite format 3\0....").unwrap();
        let text = import(&options(dir.path(), &sqlite))
            .unwrap_err()
            .to_string();
        assert!(text.contains("sqlite3"), "{text}");

        let mut o = options(dir.path(), &bag);
        o.image_topic = Some("/camera/image_raw".into());
        let text = import(&o).unwrap_err().to_string();
        assert!(
            text.contains("/camera/image_raw")
                && text.contains("/cam (sensor_msgs/msg/Image, 20 messages)")
                && text.contains("/ackermann (ackermann_msgs/msg/AckermannDriveStamped"),
            "{text}"
        );

        let mut o = options(dir.path(), &bag);
        o.command_topic = Some("/depth".into());
        let text = import(&o).unwrap_err().to_string();
        assert!(
            text.contains("not supported") && text.contains("sensor_msgs/msg/Image"),
            "{text}"
        );

        for name in ["cut.mcap", "flipped.mcap", "old.mcap"] {
            std::fs::remove_file(dir.path().join(name)).unwrap();
        }
        assert_eq!(names(dir.path()), before, "something was left behind");
    }

    #[test]
    fn bad_messages_are_refused_with_their_place() {
        let dir = tempfile::tempdir().unwrap();
        let bag = dir.path().join("bad.mcap");
        let mut cam: Vec<(u64, Vec<u8>)> = (0..5).map(|i| rgb(i * 100 * MS, 1)).collect();
        cam[3].1.truncate(30);
        let yuv = dir.path().join("yuv.mcap");
        let cmd: Vec<(u64, Vec<u8>)> = (0..10)
            .map(|i| (i * 50 * MS, synthetic::twist(1.0, 0.0, false)))
            .collect();
        write_bag(
            &bag,
            &[
                ("/cam", "sensor_msgs/msg/Image", cam),
                ("/cmd_vel", "geometry_msgs/msg/Twist", cmd.clone()),
            ],
        );
        let e = import(&options(dir.path(), &bag)).unwrap_err();
        let text = e.to_string();
        assert!(
            matches!(e, Ros2Error::BadMessage { index: 3, .. }),
            "{text}"
        );
        assert!(
            text.contains("bad.mcap") && text.contains("/cam") && text.contains("byte offset"),
            "{text}"
        );

        let px = vec![0u8; 16];
        write_bag(
            &yuv,
            &[
                (
                    "/cam",
                    "sensor_msgs/msg/Image",
                    vec![(0, synthetic::image(0, 2, 4, "yuv422", &px, false))],
                ),
                ("/cmd_vel", "geometry_msgs/msg/Twist", cmd),
            ],
        );
        let text = import(&options(dir.path(), &yuv)).unwrap_err().to_string();
        assert!(
            text.contains("yuv422") && text.contains("not supported") && text.contains("rgb8"),
            "{text}"
        );
        assert!(!dir.path().join("out.parquet").exists());
    }
}
