//! Reading frame datasets: [`FrameReader`] (the metadata checked on open, row groups decoded and
//! checked against what the writer promised, `verify`'s full pass).

use super::*;

/// A validated frame dataset, read row group by row group.
pub struct FrameReader {
    path: PathBuf,
    file: File,
    meta: ArrowReaderMetadata,
    info: DatasetInfo,
    row_offsets: Vec<u64>,
    /// Per row group and sensor (canonical order): whether every pixel value has been checked
    /// already, so passes after the first (training epochs) skip the per-pixel rule.
    pixels_checked: Vec<[AtomicBool; 3]>,
}

impl FrameReader {
    /// Opens a dataset and validates its metadata (schema version, image specs within
    /// [`MAX_IMAGE_SIDE`], rows within [`MAX_DATASET_ROWS`] and equal to the row groups' sum, the
    /// stored metadata hash, no unknown keys), its columns (names and types), and the byte length
    /// of the first stored image of every image column against its declared shape, so nothing
    /// is sized from a shape the data contradicts. Reads the footer and one page per image column.
    pub fn open(path: &Path) -> Result<Self> {
        let (file, meta) = pq::open(path)?;
        Self::from_opened(path, file, meta)
    }

    /// [`FrameReader::open`] on a file [`pq::open`] has already opened and checked.
    pub(crate) fn from_opened(path: &Path, file: File, meta: ArrowReaderMetadata) -> Result<Self> {
        let json =
            pq::kv_value(&meta, DATASET_METADATA_KEY).ok_or_else(|| FormatError::NoMetadata {
                path: path.to_path_buf(),
            })?;
        let info: DatasetInfo =
            parse_versioned(path, json, "schema_version", DATASET_SCHEMA_VERSION)?;
        let mut seen = BTreeSet::new();
        for spec in &info.images {
            spec.check()
                .map_err(|d| FormatError::bad_metadata(path, d))?;
            if !seen.insert(spec.sensor) {
                return Err(FormatError::bad_metadata(
                    path,
                    format!("sensor {} declared twice", spec.sensor),
                ));
            }
        }
        let schema = meta.schema().clone();
        for (name, t) in META_COLUMNS.iter() {
            pq::require_column(path, &schema, name, t)?;
        }
        for spec in &info.images {
            pq::require_column(path, &schema, spec.sensor.column(), &DataType::Binary)?;
        }
        if info.labelled {
            for (name, t, _) in LABEL_COLUMNS.iter() {
                pq::require_column(path, &schema, name, t)?;
            }
        }
        if info.rows > MAX_DATASET_ROWS {
            return Err(FormatError::bad_metadata(
                path,
                format!(
                    "metadata declares {} rows, more than the limit of {MAX_DATASET_ROWS}",
                    info.rows
                ),
            ));
        }
        // The limits above come first: they hold for files of any writer, hashed or not.
        check_info_text(path, json, &info)?;
        let md = meta.metadata();
        let file_rows = md.file_metadata().num_rows();
        if u64::try_from(file_rows).ok() != Some(info.rows) {
            return Err(FormatError::bad_metadata(
                path,
                format!("metadata declares {} rows, file has {file_rows}", info.rows),
            ));
        }
        let mut row_offsets = Vec::with_capacity(md.num_row_groups());
        let mut acc = 0u64;
        for (i, rg) in md.row_groups().iter().enumerate() {
            let n = u64::try_from(rg.num_rows())
                .ok()
                .filter(|n| *n <= MAX_READ_ROW_GROUP_ROWS)
                .ok_or_else(|| {
                    FormatError::corrupt(
                        path,
                        format!(
                            "row group {i} declares {} rows (at most {MAX_READ_ROW_GROUP_ROWS} are read)",
                            rg.num_rows()
                        ),
                    )
                })?;
            row_offsets.push(acc);
            acc += n;
        }
        if acc != info.rows {
            return Err(FormatError::corrupt(
                path,
                format!(
                    "row groups hold {acc} rows, the file declares {}",
                    info.rows
                ),
            ));
        }
        let pixels_checked = row_offsets.iter().map(|_| Default::default()).collect();
        let reader = FrameReader {
            path: path.to_path_buf(),
            file,
            meta,
            info,
            row_offsets,
            pixels_checked,
        };
        reader.check_first_images()?;
        Ok(reader)
    }

    /// Checks the byte length of the first stored image of every image column against its
    /// declared shape, so nothing is sized from a declared shape that the data contradicts. Reads
    /// only the first page of each image column.
    fn check_first_images(&self) -> Result<()> {
        let Some(group) = self
            .meta
            .metadata()
            .row_groups()
            .iter()
            .position(|rg| rg.num_rows() > 0)
        else {
            return Ok(());
        };
        for spec in &self.info.images {
            let idx = pq::require_column(
                &self.path,
                self.meta.schema(),
                spec.sensor.column(),
                &DataType::Binary,
            )?;
            let file = self
                .file
                .try_clone()
                .map_err(|e| FormatError::io(&self.path, e))?;
            let mut reader =
                ParquetRecordBatchReaderBuilder::new_with_metadata(file, self.meta.clone())
                    .with_row_groups(vec![group])
                    .with_projection(ProjectionMask::roots(self.meta.parquet_schema(), [idx]))
                    .with_batch_size(1)
                    .build()
                    .map_err(|e| FormatError::corrupt(&self.path, e))?;
            let batch = match reader.next() {
                Some(b) => b.map_err(|e| FormatError::corrupt(&self.path, e))?,
                None => {
                    return Err(FormatError::corrupt(
                        &self.path,
                        format!("row group {group} yields no rows"),
                    ))
                }
            };
            let cols = Columns {
                path: &self.path,
                batch: &batch,
            };
            let col = cols.get::<BinaryArray>(spec.sensor.column(), "Binary")?;
            let found = if col.is_empty() || col.is_null(0) {
                0
            } else {
                col.value(0).len()
            };
            if found != spec.byte_len() {
                return Err(FormatError::ImageShape {
                    path: self.path.clone(),
                    row: self.row_offsets[group],
                    column: spec.sensor.column().to_string(),
                    expected: spec.byte_len(),
                    found,
                });
            }
        }
        Ok(())
    }

    /// The dataset's metadata.
    pub fn info(&self) -> &DatasetInfo {
        &self.info
    }

    /// The file this reader reads.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Number of row groups.
    pub fn num_row_groups(&self) -> usize {
        self.row_offsets.len()
    }

    /// Reads row group `i`, decoding only the image columns of `sensors` (each must be present).
    /// Checks every image's byte length against its declared shape, every label (steering finite
    /// in [-1, 1], throttle finite, speed finite and >= 0) and, on the first read of each row group
    /// and sensor through this reader, every pixel value (depth >= 0 or +inf).
    pub fn read_row_group(&self, i: usize, sensors: &[Sensor]) -> Result<Vec<Frame>> {
        if i >= self.num_row_groups() {
            return Err(FormatError::invalid(
                &self.path,
                format!(
                    "row group {i} out of range (file has {})",
                    self.num_row_groups()
                ),
            ));
        }
        let mut wanted: Vec<&ImageSpec> = Vec::new();
        for &s in sensors {
            let spec = self.info.image(s).ok_or_else(|| {
                FormatError::invalid(&self.path, format!("dataset has no {} images", s))
            })?;
            if !wanted.iter().any(|w| w.sensor == s) {
                wanted.push(spec);
            }
        }
        let schema = self.meta.schema();
        let mut names: Vec<&str> = META_COLUMNS.iter().map(|(n, _)| *n).collect();
        names.extend(wanted.iter().map(|s| s.sensor.column()));
        if self.info.labelled {
            names.extend(LABEL_COLUMNS.iter().map(|(n, _, _)| *n));
        }
        let mut indices = Vec::with_capacity(names.len());
        for n in &names {
            let (idx, _) =
                schema
                    .column_with_name(n)
                    .ok_or_else(|| FormatError::MissingColumn {
                        path: self.path.clone(),
                        column: n.to_string(),
                    })?;
            indices.push(idx);
        }
        let file = self
            .file
            .try_clone()
            .map_err(|e| FormatError::io(&self.path, e))?;
        let rows_in_group = self.meta.metadata().row_group(i).num_rows().max(1) as usize;
        let reader = ParquetRecordBatchReaderBuilder::new_with_metadata(file, self.meta.clone())
            .with_row_groups(vec![i])
            .with_projection(ProjectionMask::roots(self.meta.parquet_schema(), indices))
            .with_batch_size(rows_in_group)
            .build()
            .map_err(|e| FormatError::corrupt(&self.path, e))?;
        let mut out = Vec::new();
        let mut row = self.row_offsets[i];
        for batch in reader {
            let batch = batch.map_err(|e| FormatError::corrupt(&self.path, e))?;
            let cols = Columns {
                path: &self.path,
                batch: &batch,
            };
            for (n, _) in META_COLUMNS.iter() {
                cols.no_nulls(n)?;
            }
            let scene = cols.get::<StringArray>("scene_id", "Utf8")?;
            let episode = cols.get::<UInt32Array>("episode_index", "UInt32")?;
            let frame = cols.get::<UInt32Array>("frame_index", "UInt32")?;
            let ts = cols.get::<UInt64Array>("timestamp_ns", "UInt64")?;
            let style = cols.get::<StringArray>("style", "Utf8")?;
            let seed = cols.get::<UInt64Array>("world_seed", "UInt64")?;
            let weather = cols.get::<StringArray>("weather", "Utf8")?;
            let mut images = Vec::new();
            for spec in &wanted {
                images.push((
                    *spec,
                    cols.get::<BinaryArray>(spec.sensor.column(), "Binary")?,
                ));
            }
            let labels = if self.info.labelled {
                for (n, _, nullable) in LABEL_COLUMNS.iter() {
                    if !nullable {
                        cols.no_nulls(n)?;
                    }
                }
                Some((
                    cols.get::<Float32Array>("action.steering", "Float32")?,
                    cols.get::<Float32Array>("action.throttle", "Float32")?,
                    cols.get::<Float32Array>("observation.speed", "Float32")?,
                    cols.get::<StringArray>("challenge", "Utf8")?,
                ))
            } else {
                None
            };
            for r in 0..batch.num_rows() {
                let mut imgs = BTreeMap::new();
                for (spec, col) in &images {
                    let found = if col.is_null(r) {
                        0
                    } else {
                        col.value(r).len()
                    };
                    if col.is_null(r) || found != spec.byte_len() {
                        return Err(FormatError::ImageShape {
                            path: self.path.clone(),
                            row,
                            column: spec.sensor.column().to_string(),
                            expected: spec.byte_len(),
                            found,
                        });
                    }
                    if !self.pixels_checked[i][sensor_slot(spec.sensor)].load(Ordering::Relaxed) {
                        check_pixels(spec.sensor, col.value(r)).map_err(|d| {
                            FormatError::bad_value(
                                &self.path,
                                format!("row {row}, column {}", spec.sensor.column()),
                                d,
                            )
                        })?;
                    }
                    imgs.insert(spec.sensor, col.value(r).to_vec());
                }
                let labels = labels.map(|(s, t, v, c)| FrameLabels {
                    steering: s.value(r),
                    throttle: t.value(r),
                    speed: v.value(r),
                    challenge: (!c.is_null(r)).then(|| c.value(r).to_string()),
                });
                if let Some(l) = &labels {
                    check_labels(l).map_err(|(col, d)| {
                        FormatError::bad_value(&self.path, format!("row {row}, column {col}"), d)
                    })?;
                }
                out.push(Frame {
                    meta: FrameMeta {
                        scene_id: scene.value(r).to_string(),
                        episode_index: episode.value(r),
                        frame_index: frame.value(r),
                        timestamp_ns: ts.value(r),
                        style: style.value(r).to_string(),
                        world_seed: seed.value(r),
                        weather: weather.value(r).to_string(),
                    },
                    labels,
                    images: imgs,
                });
                row += 1;
            }
        }
        for spec in &wanted {
            self.pixels_checked[i][sensor_slot(spec.sensor)].store(true, Ordering::Relaxed);
        }
        Ok(out)
    }

    /// Reads every row group (see [`FrameReader::read_row_group`]).
    pub fn read_all(&self, sensors: &[Sensor]) -> Result<Vec<Frame>> {
        // Capacity from the data as it comes, not from the declared row count.
        let mut out = Vec::with_capacity(self.info.rows.min(MAX_ROW_GROUP_ROWS as u64) as usize);
        for i in 0..self.num_row_groups() {
            out.extend(self.read_row_group(i, sensors)?);
        }
        Ok(out)
    }

    /// Reads the whole dataset once, every column, and checks what its metadata claims about it:
    /// the content hash (see [`FrameWriter`]), the number of rows and episodes, and (as every read
    /// does) image sizes, pixel values and labels. A dataset without a metadata hash (an older
    /// writer's) also has its per-sensor statistics recomputed and compared; with one, the
    /// statistics are already covered by that hash. Costs one decode of every row group with all
    /// its image columns plus SHA-256 over the rows; nothing is kept beyond one row group.
    pub fn verify(&self) -> Result<()> {
        let sensors = self.info.sensors();
        let mut hasher = Sha256::new();
        let recompute_stats = self.info.metadata_hash.is_none();
        let mut stats: Vec<StatsAcc> = self
            .info
            .images
            .iter()
            .map(|s| StatsAcc::new(s.sensor.channels()))
            .collect();
        let mut episodes = BTreeSet::new();
        let mut rows = 0u64;
        for g in 0..self.num_row_groups() {
            for frame in self.read_row_group(g, &sensors)? {
                if frame.labels.is_some() != self.info.labelled {
                    return Err(FormatError::corrupt(
                        &self.path,
                        format!("row {rows}: labels present/absent against the metadata"),
                    ));
                }
                hash_row(&mut hasher, &self.info.images, &frame);
                if recompute_stats {
                    for (acc, spec) in stats.iter_mut().zip(&self.info.images) {
                        if let Some(data) = frame.images.get(&spec.sensor) {
                            acc.add(spec.sensor, data);
                        }
                    }
                }
                episodes.insert(frame.meta.episode_index);
                rows += 1;
            }
        }
        let computed = crate::hash::hex(&hasher.finalize());
        crate::hash::check_stored(
            &self.path,
            "content_hash",
            &self.info.content_hash,
            &computed,
        )?;
        if rows != self.info.rows {
            return Err(FormatError::corrupt(
                &self.path,
                format!("read {rows} rows, metadata declares {}", self.info.rows),
            ));
        }
        if episodes.len() as u64 != u64::from(self.info.episodes) {
            return Err(FormatError::bad_metadata(
                &self.path,
                format!(
                    "metadata declares {} episodes, the rows hold {}",
                    self.info.episodes,
                    episodes.len()
                ),
            ));
        }
        for (acc, spec) in stats.iter().zip(&self.info.images) {
            let name = spec.sensor.name();
            if recompute_stats && self.info.stats.get(name) != Some(&acc.finish()) {
                return Err(FormatError::bad_metadata(
                    &self.path,
                    format!("stored {name} statistics differ from the ones the images give"),
                ));
            }
        }
        if self.info.stats.len() != self.info.images.len() {
            return Err(FormatError::bad_metadata(
                &self.path,
                "statistics are stored for sensors the dataset does not hold",
            ));
        }
        Ok(())
    }

    /// Reads identity and labels of every row, without decoding any image column.
    pub fn read_meta(&self) -> Result<Vec<(FrameMeta, Option<FrameLabels>)>> {
        Ok(self
            .read_all(&[])?
            .into_iter()
            .map(|f| (f.meta, f.labels))
            .collect())
    }
}
