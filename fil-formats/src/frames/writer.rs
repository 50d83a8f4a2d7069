//! Writing frame datasets: [`FrameWriter`] (rows buffered into row groups, per-channel statistics,
//! the content hash; a temporary file renamed into place by `finish`).

use super::*;

#[derive(Default)]
struct Pending {
    scene_id: Vec<String>,
    episode_index: Vec<u32>,
    frame_index: Vec<u32>,
    timestamp_ns: Vec<u64>,
    style: Vec<String>,
    world_seed: Vec<u64>,
    weather: Vec<String>,
    images: Vec<Vec<Vec<u8>>>,
    steering: Vec<f32>,
    throttle: Vec<f32>,
    speed: Vec<f32>,
    challenge: Vec<Option<String>>,
}

/// Streams frames into a temporary Parquet file; [`FrameWriter::finish`] adds the
/// [`DatasetInfo`] metadata and renames the file into place. Dropping the writer without `finish`
/// removes the temporary file.
///
/// The content hash is SHA-256 over, for each row in order: `scene_id`, the three-plus-one
/// integers `episode_index` (u32), `frame_index` (u32), `timestamp_ns` (u64), `style`,
/// `world_seed` (u64), `weather`, then each image as (sensor name, bytes), then a label flag byte
/// (0/1) followed when 1 by steering, throttle, speed (f32) and the challenge (flag byte + string).
/// Integers and floats are little-endian; strings and byte strings are prefixed by their length as
/// u64 LE.
pub struct FrameWriter {
    writer: Option<ArrowWriter<BufWriter<File>>>,
    temp: TempFile,
    path: PathBuf,
    schema: Arc<Schema>,
    images: Vec<ImageSpec>,
    labelled: bool,
    provenance: serde_json::Value,
    pending: Pending,
    stats: Vec<StatsAcc>,
    hasher: Sha256,
    rows: u64,
    episodes: BTreeSet<u32>,
}

impl FrameWriter {
    /// Starts a dataset with the given image columns (any order; stored in canonical sensor order,
    /// each sensor at most once) and label columns when `labelled`.
    pub fn create(
        path: &Path,
        images: Vec<ImageSpec>,
        labelled: bool,
        provenance: serde_json::Value,
    ) -> Result<Self> {
        let mut images = images;
        images.sort_by_key(|s| s.sensor);
        for pair in images.windows(2) {
            if pair[0].sensor == pair[1].sensor {
                return Err(FormatError::invalid(
                    path,
                    format!("sensor {} listed twice", pair[0].sensor),
                ));
            }
        }
        for spec in &images {
            spec.check().map_err(|d| FormatError::invalid(path, d))?;
        }
        let schema = frame_schema(&images, labelled);
        let temp = TempFile::create(path)?;
        let file = BufWriter::new(temp.try_clone_file()?);
        let writer =
            ArrowWriter::try_new(file, schema.clone(), Some(pq::writer_properties(vec![])))
                .map_err(|e| pq::parquet_err(path, e))?;
        let stats = images
            .iter()
            .map(|s| StatsAcc::new(s.sensor.channels()))
            .collect();
        Ok(FrameWriter {
            writer: Some(writer),
            temp,
            path: path.to_path_buf(),
            schema,
            pending: Pending {
                images: vec![Vec::new(); images.len()],
                ..Pending::default()
            },
            images,
            labelled,
            provenance,
            stats,
            hasher: Sha256::new(),
            rows: 0,
            episodes: BTreeSet::new(),
        })
    }

    /// Appends one row. Checks that exactly the declared sensors are present with the declared byte
    /// lengths, and that labels are present iff the dataset is labelled (finite, steering in
    /// [-1, 1]).
    pub fn push(&mut self, frame: &Frame) -> Result<()> {
        let path = &self.path;
        let declared: Vec<Sensor> = self.images.iter().map(|s| s.sensor).collect();
        let given: Vec<Sensor> = frame.images.keys().copied().collect();
        if declared != given {
            return Err(FormatError::invalid(
                path,
                format!(
                    "row {}: images for {given:?}, dataset declares {declared:?}",
                    self.rows
                ),
            ));
        }
        for spec in &self.images {
            let data = &frame.images[&spec.sensor];
            if data.len() != spec.byte_len() {
                return Err(FormatError::ImageShape {
                    path: path.clone(),
                    row: self.rows,
                    column: spec.sensor.column().to_string(),
                    expected: spec.byte_len(),
                    found: data.len(),
                });
            }
            check_pixels(spec.sensor, data).map_err(|d| {
                FormatError::bad_value(
                    path,
                    format!("row {}, column {}", self.rows, spec.sensor.column()),
                    d,
                )
            })?;
        }
        match (&frame.labels, self.labelled) {
            (Some(l), true) => {
                check_labels(l).map_err(|(col, d)| {
                    FormatError::bad_value(path, format!("row {}, column {col}", self.rows), d)
                })?;
            }
            (None, false) => {}
            (Some(_), false) => {
                return Err(FormatError::invalid(
                    path,
                    format!("row {}: labels given for an unlabelled dataset", self.rows),
                ))
            }
            (None, true) => {
                return Err(FormatError::invalid(
                    path,
                    format!("row {}: labels missing in a labelled dataset", self.rows),
                ))
            }
        }

        let m = &frame.meta;
        hash_row(&mut self.hasher, &self.images, frame);
        for (i, spec) in self.images.iter().enumerate() {
            let data = &frame.images[&spec.sensor];
            self.stats[i].add(spec.sensor, data);
            self.pending.images[i].push(data.clone());
        }
        if let Some(l) = &frame.labels {
            self.pending.steering.push(l.steering);
            self.pending.throttle.push(l.throttle);
            self.pending.speed.push(l.speed);
            self.pending.challenge.push(l.challenge.clone());
        }
        let p = &mut self.pending;
        p.scene_id.push(m.scene_id.clone());
        p.episode_index.push(m.episode_index);
        p.frame_index.push(m.frame_index);
        p.timestamp_ns.push(m.timestamp_ns);
        p.style.push(m.style.clone());
        p.world_seed.push(m.world_seed);
        p.weather.push(m.weather.clone());
        self.episodes.insert(m.episode_index);
        self.rows += 1;
        if self.pending.scene_id.len() >= MAX_ROW_GROUP_ROWS {
            self.flush()?;
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<()> {
        if self.pending.scene_id.is_empty() {
            return Ok(());
        }
        let p = std::mem::take(&mut self.pending);
        self.pending.images = vec![Vec::new(); self.images.len()];
        let mut cols: Vec<ArrayRef> = vec![
            Arc::new(StringArray::from(p.scene_id)),
            Arc::new(UInt32Array::from(p.episode_index)),
            Arc::new(UInt32Array::from(p.frame_index)),
            Arc::new(UInt64Array::from(p.timestamp_ns)),
            Arc::new(StringArray::from(p.style)),
            Arc::new(UInt64Array::from(p.world_seed)),
            Arc::new(StringArray::from(p.weather)),
        ];
        for imgs in &p.images {
            let refs: Vec<&[u8]> = imgs.iter().map(|v| v.as_slice()).collect();
            cols.push(Arc::new(BinaryArray::from_vec(refs)));
        }
        if self.labelled {
            cols.push(Arc::new(Float32Array::from(p.steering)));
            cols.push(Arc::new(Float32Array::from(p.throttle)));
            cols.push(Arc::new(Float32Array::from(p.speed)));
            cols.push(Arc::new(StringArray::from(p.challenge)));
        }
        let batch = RecordBatch::try_new(self.schema.clone(), cols)
            .map_err(|e| pq::arrow_err(&self.path, e))?;
        let writer = self
            .writer
            .as_mut()
            .ok_or_else(|| FormatError::invalid(&self.path, "frame writer already finished"))?;
        writer
            .write(&batch)
            .map_err(|e| pq::parquet_err(&self.path, e))?;
        writer.flush().map_err(|e| pq::parquet_err(&self.path, e))
    }

    /// Rows pushed so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Writes the remaining rows and the [`DatasetInfo`] metadata, then renames the file into
    /// place. Returns the stored info.
    pub fn finish(mut self) -> Result<DatasetInfo> {
        self.flush()?;
        let stats = self
            .images
            .iter()
            .zip(&self.stats)
            .map(|(spec, acc)| (spec.sensor.name().to_string(), acc.finish()))
            .collect();
        let info = DatasetInfo {
            schema_version: DATASET_SCHEMA_VERSION,
            images: self.images.clone(),
            labelled: self.labelled,
            rows: self.rows,
            episodes: self.episodes.len() as u32,
            stats,
            provenance: self.provenance.clone(),
            content_hash: crate::hash::hex(&self.hasher.clone().finalize()),
            metadata_hash: None,
        };
        let bare = to_canonical_string(&info).map_err(|e| FormatError::invalid(&self.path, e))?;
        let hash = crate::hash::sha256_hex(bare.as_bytes());
        let info = DatasetInfo {
            metadata_hash: Some(hash.clone()),
            ..info
        };
        let json = to_canonical_string(&info).map_err(|e| FormatError::invalid(&self.path, e))?;
        if json.replacen(metadata_hash_text(&hash).as_str(), "", 1) != bare {
            return Err(FormatError::invalid(
                &self.path,
                "internal: metadata_hash does not sit where the reader expects it",
            ));
        }
        let mut writer = self
            .writer
            .take()
            .ok_or_else(|| FormatError::invalid(&self.path, "frame writer already finished"))?;
        writer.append_key_value_metadata(KeyValue::new(DATASET_METADATA_KEY.to_string(), json));
        let buf = writer
            .into_inner()
            .map_err(|e| pq::parquet_err(&self.path, e))?;
        buf.into_inner()
            .map_err(|e| FormatError::io(&self.path, e.into_error()))?;
        let FrameWriter { temp, .. } = self;
        temp.commit()?;
        Ok(info)
    }
}
