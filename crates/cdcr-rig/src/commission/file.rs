//! Storing what commissioning found in the rig configuration file (the JSON
//! [`RigConfig`] the bridge and `cdcr-rig` take), atomically, the previous file kept.
//!
//! Only what commissioning owns changes: each `spools[i].zero` and `imu_mounting`; every other
//! field stays as the file has it (fields it leaves out keep their defaults). The file is then
//! checked to be a valid [`RigConfig`] before anything is written.
//!
//! The write: the new text goes to a temporary file in the same directory (`.NAME.tmp-PID`),
//! flushed to disk; the present file, if any, is copied to `NAME.bak` (through its own
//! temporary file and a rename, so a crash leaves either the old backup or the new one); then
//! the temporary file is renamed over `NAME` (atomic on POSIX filesystems: a reader sees the
//! old file or the new one, never a part) and the directory flushed. So `rig.json` is
//! commissioned and its previous version is `rig.json.bak`.

use std::fs::{self, File, OpenOptions};
use std::io::Write as _;
use std::path::{Path, PathBuf};

use crate::select::RigConfig;

use super::report::CommissionResult;

/// Why the configuration file could not be updated.
#[derive(Debug, thiserror::Error)]
pub enum ConfigFileError {
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The present file is not JSON, or not an object.
    #[error("{path}: {reason}")]
    Json {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The updated configuration does not validate.
    #[error("the commissioned configuration is not valid: {0}")]
    Invalid(String),
}

/// Where the configuration went.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct SavedConfig {
    /// The configuration file, commissioned.
    pub path: PathBuf,
    /// The previous version, if there was one (`NAME.bak`).
    pub previous: Option<PathBuf>,
}

/// The backup of `path`: `NAME.bak` beside it.
#[must_use]
pub fn backup_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".bak");
    path.with_file_name(name)
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ConfigFileError + '_ {
    move |source| ConfigFileError::Io {
        path: path.to_owned(),
        source,
    }
}

/// `original` (a configuration's JSON text; `None`: the default configuration) with `result`'s
/// zeros and mounting, as pretty JSON; checked to be a valid [`RigConfig`].
///
/// # Errors
/// [`ConfigFileError::Json`] for text that is not a JSON object (`path` names it in the
/// error), [`ConfigFileError::Invalid`] if the result does not validate.
pub fn commissioned_json(
    original: Option<&str>,
    result: &CommissionResult,
    path: &Path,
) -> Result<String, ConfigFileError> {
    let json = |reason: String| ConfigFileError::Json {
        path: path.to_owned(),
        reason,
    };
    let mut value: serde_json::Value = match original {
        Some(text) => serde_json::from_str(text).map_err(|e| json(e.to_string()))?,
        None => serde_json::Value::Object(serde_json::Map::new()),
    };
    let object = value
        .as_object_mut()
        .ok_or_else(|| json("a rig configuration is a JSON object".into()))?;
    let spools = match object.get("spools") {
        Some(s) => s.clone(),
        None => serde_json::to_value(RigConfig::default().spools)
            .map_err(|e| ConfigFileError::Invalid(e.to_string()))?,
    };
    let mut spools = match spools {
        serde_json::Value::Array(items) if items.len() == 4 => items,
        _ => return Err(json("spools must be an array of four spools".into())),
    };
    for (spool, zero) in spools.iter_mut().zip(result.zeros) {
        let Some(spool) = spool.as_object_mut() else {
            return Err(json("each spool must be an object".into()));
        };
        spool.insert("zero".into(), serde_json::Value::from(zero));
    }
    object.insert("spools".into(), serde_json::Value::Array(spools));
    if let Some(mounting) = result.mounting {
        let m =
            serde_json::to_value(mounting).map_err(|e| ConfigFileError::Invalid(e.to_string()))?;
        object.insert("imu_mounting".into(), m);
    }
    let config: RigConfig = serde_json::from_value(value.clone())
        .map_err(|e| ConfigFileError::Invalid(e.to_string()))?;
    config
        .validate()
        .map_err(|e| ConfigFileError::Invalid(e.to_string()))?;
    let mut text = serde_json::to_string_pretty(&value)
        .map_err(|e| ConfigFileError::Invalid(e.to_string()))?;
    text.push('\n');
    Ok(text)
}

/// Writes `text` to `path` atomically, the present file kept as [`backup_path`] (see the
/// [module documentation](self)).
///
/// # Errors
/// [`ConfigFileError::Io`]; `path` is then unchanged.
pub fn write_atomically(path: &Path, text: &str) -> Result<SavedConfig, ConfigFileError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_owned(),
        _ => PathBuf::from("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| ConfigFileError::Io {
            path: path.to_owned(),
            source: std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a file name"),
        })?
        .to_string_lossy()
        .into_owned();
    let temporary = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let written = (|| {
        let mut file = OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .open(&temporary)?;
        file.write_all(text.as_bytes())?;
        file.sync_all()
    })();
    if let Err(e) = written {
        let _ = fs::remove_file(&temporary);
        return Err(io(&temporary)(e));
    }
    let previous = if path.exists() {
        let backup = backup_path(path);
        let staged = dir.join(format!(".{name}.bak.tmp-{}", std::process::id()));
        let copied = fs::copy(path, &staged)
            .and_then(|_| File::open(&staged)?.sync_all())
            .and_then(|()| fs::rename(&staged, &backup));
        if let Err(e) = copied {
            let _ = fs::remove_file(&staged);
            let _ = fs::remove_file(&temporary);
            return Err(io(&backup)(e));
        }
        Some(backup)
    } else {
        None
    };
    if let Err(e) = fs::rename(&temporary, path) {
        let _ = fs::remove_file(&temporary);
        return Err(io(path)(e));
    }
    // The renames reach the disk with the directory (not every platform can flush one).
    if let Ok(d) = File::open(&dir) {
        let _ = d.sync_all();
    }
    Ok(SavedConfig {
        path: path.to_owned(),
        previous,
    })
}

/// Stores `result` in the configuration file `path` (created if it does not exist): what the
/// CLI and the bridge call after [`CommissionStatus::Done`](super::CommissionStatus::Done).
///
/// # Errors
/// [`ConfigFileError`]; the file is then unchanged.
pub fn save_commissioning(
    path: &Path,
    result: &CommissionResult,
) -> Result<SavedConfig, ConfigFileError> {
    let original = if path.exists() {
        Some(fs::read_to_string(path).map_err(io(path))?)
    } else {
        None
    };
    let text = commissioned_json(original.as_deref(), result, path)?;
    write_atomically(path, &text)
}
