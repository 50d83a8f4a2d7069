//! Parquet plumbing shared by [`crate::frames`] and [`crate::tables`]: writer settings, opening
//! with typed errors, key/value metadata and schema checks.

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use arrow_array::{Array, ArrayRef, RecordBatch};
use arrow_schema::{DataType, Schema};
use parquet::arrow::arrow_reader::{ArrowReaderMetadata, ArrowReaderOptions};
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;

use crate::error::{FormatError, Result};

/// Most rows per row group in every file we write.
pub const MAX_ROW_GROUP_ROWS: usize = 256;

/// Writer settings for every Parquet file: ZSTD (default level), bounded row groups, and `kv`
/// as file key/value metadata.
pub(crate) fn writer_properties(kv: Vec<KeyValue>) -> WriterProperties {
    WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .set_max_row_group_row_count(Some(MAX_ROW_GROUP_ROWS))
        .set_key_value_metadata(if kv.is_empty() { None } else { Some(kv) })
        .build()
}

pub(crate) fn parquet_err(path: &Path, e: parquet::errors::ParquetError) -> FormatError {
    FormatError::invalid(path, format!("Parquet write failed: {e}"))
}

pub(crate) fn arrow_err(path: &Path, e: arrow_schema::ArrowError) -> FormatError {
    FormatError::invalid(path, format!("Arrow error: {e}"))
}

/// Opens a Parquet file and parses its footer.
pub(crate) fn open(path: &Path) -> Result<(File, ArrowReaderMetadata)> {
    let file = File::open(path).map_err(|e| FormatError::io(path, e))?;
    let mut magic = [0u8; 4];
    {
        use std::io::Read;
        let mut f = &file;
        if f.read_exact(&mut magic).is_err() || &magic != b"PAR1" {
            return Err(FormatError::corrupt(
                path,
                "not a Parquet file (bad magic bytes)",
            ));
        }
    }
    let meta = ArrowReaderMetadata::load(&file, ArrowReaderOptions::new())
        .map_err(|e| FormatError::corrupt(path, format!("unreadable Parquet footer: {e}")))?;
    let len = file.metadata().map_err(|e| FormatError::io(path, e))?.len();
    check_layout(path, &meta, len)?;
    crate::pages::check_pages(path, &file, &meta)?;
    Ok((file, meta))
}

/// Checks what the footer says about where the data lies before anything reads it (the parquet
/// crate panics on a negative offset): every column chunk's pages start at a non-negative offset
/// and end inside the file, and every row group's row count is non-negative.
fn check_layout(path: &Path, meta: &ArrowReaderMetadata, file_len: u64) -> Result<()> {
    for (g, rg) in meta.metadata().row_groups().iter().enumerate() {
        if rg.num_rows() < 0 {
            return Err(FormatError::corrupt(
                path,
                format!("row group {g} declares {} rows", rg.num_rows()),
            ));
        }
        for (c, col) in rg.columns().iter().enumerate() {
            let start = col
                .dictionary_page_offset()
                .unwrap_or(col.data_page_offset());
            let size = col.compressed_size();
            let inside = start >= 0
                && col.data_page_offset() >= 0
                && size >= 0
                && (start as u64)
                    .checked_add(size as u64)
                    .is_some_and(|end| end <= file_len);
            if !inside {
                return Err(FormatError::corrupt(
                    path,
                    format!(
                        "row group {g}, column {c}: pages at offset {start}, {size} bytes, outside the {file_len}-byte file"
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// The file-level key/value metadata value under `key`.
pub(crate) fn kv_value<'a>(meta: &'a ArrowReaderMetadata, key: &str) -> Option<&'a str> {
    meta.metadata()
        .file_metadata()
        .key_value_metadata()?
        .iter()
        .find(|kv| kv.key == key)
        .and_then(|kv| kv.value.as_deref())
}

/// Checks that `schema` has `name` with type `expected`; returns its index.
pub(crate) fn require_column(
    path: &Path,
    schema: &Schema,
    name: &str,
    expected: &DataType,
) -> Result<usize> {
    let (i, field) = schema
        .column_with_name(name)
        .ok_or_else(|| FormatError::MissingColumn {
            path: path.to_path_buf(),
            column: name.to_string(),
        })?;
    if field.data_type() != expected {
        return Err(FormatError::WrongType {
            path: path.to_path_buf(),
            column: name.to_string(),
            expected: expected.to_string(),
            found: field.data_type().to_string(),
        });
    }
    Ok(i)
}

/// Typed access to the columns of a record batch read from `path`.
pub(crate) struct Columns<'a> {
    pub path: &'a Path,
    pub batch: &'a RecordBatch,
}

impl<'a> Columns<'a> {
    fn column(&self, name: &str) -> Result<&'a ArrayRef> {
        self.batch
            .column_by_name(name)
            .ok_or_else(|| FormatError::MissingColumn {
                path: self.path.to_path_buf(),
                column: name.to_string(),
            })
    }

    /// Column `name` downcast to `T`.
    pub fn get<T: Array + 'static>(&self, name: &str, expected: &str) -> Result<&'a T> {
        let col = self.column(name)?;
        col.as_any()
            .downcast_ref::<T>()
            .ok_or_else(|| FormatError::WrongType {
                path: self.path.to_path_buf(),
                column: name.to_string(),
                expected: expected.to_string(),
                found: col.data_type().to_string(),
            })
    }

    /// A column added to a table's layout later: `None` when the batch lacks it (an older
    /// table), else checked for `column`'s type (and for nulls when `column` is not nullable) and
    /// downcast to `T`.
    pub fn optional<T: Array + 'static>(
        &self,
        column: &(&str, DataType, bool),
        expected: &str,
    ) -> Result<Option<&'a T>> {
        let (name, dtype, nullable) = column;
        if self.batch.schema().column_with_name(name).is_none() {
            return Ok(None);
        }
        require_column(self.path, &self.batch.schema(), name, dtype)?;
        if !nullable {
            self.no_nulls(name)?;
        }
        self.get::<T>(name, expected).map(Some)
    }

    /// Fails when column `name` has a null at any row.
    pub fn no_nulls(&self, name: &str) -> Result<()> {
        let col = self.column(name)?;
        if col.null_count() > 0 {
            return Err(FormatError::invalid(
                self.path,
                format!("column {name} has {} null value(s)", col.null_count()),
            ));
        }
        Ok(())
    }
}

/// Builds a schema from `(name, type, nullable)` triples.
pub(crate) fn schema(fields: Vec<(String, DataType, bool)>) -> Arc<Schema> {
    Arc::new(Schema::new(
        fields
            .into_iter()
            .map(|(n, t, null)| arrow_schema::Field::new(n, t, null))
            .collect::<Vec<_>>(),
    ))
}
