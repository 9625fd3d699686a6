//! The page's optional basemap, for the field where there is no internet: the tiles of an
//! MBTiles file (an SQLite database, <https://github.com/mapbox/mbtiles-spec>) served by the
//! station itself under `/tiles/{z}/{x}/{y}`, or an XYZ URL template the browser fetches from.
//!
//! MBTiles numbers rows from the south (TMS); the page asks in the XYZ scheme (rows from the
//! north), so row `y` of zoom `z` is the file's `tile_row` `2^z − 1 − y`.

use rusqlite::{Connection, OpenFlags, OptionalExtension};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Why a basemap could not be used.
#[derive(Debug, thiserror::Error)]
pub enum BasemapError {
    /// The file could not be opened as an SQLite database.
    #[error("basemap {path}: {source}")]
    Open {
        /// The file.
        path: PathBuf,
        /// What SQLite said.
        source: rusqlite::Error,
    },
    /// The database is not an MBTiles file (no `tiles` table, or no tile at all).
    #[error("basemap {path} is not an MBTiles file: {reason}")]
    NotMbTiles {
        /// The file.
        path: PathBuf,
        /// What is missing.
        reason: String,
    },
    /// A tile query failed.
    #[error("reading a basemap tile: {0}")]
    Query(#[from] rusqlite::Error),
    /// An XYZ template without its `{z}`, `{x}` and `{y}`.
    #[error("basemap URL {0:?} needs {{z}}, {{x}} and {{y}}")]
    Template(String),
}

/// What the page needs to show a basemap (`GET /api/basemap`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BasemapInfo {
    /// Where the page gets tiles: `/tiles/{z}/{x}/{y}` or the XYZ template.
    pub url: String,
    /// The file's or template's name.
    pub name: String,
    /// Lowest zoom with tiles.
    pub min_zoom: u8,
    /// Highest zoom with tiles; the page enlarges these beyond it.
    pub max_zoom: u8,
    /// Credit to show, from the file's metadata.
    pub attribution: Option<String>,
}

/// A basemap: tiles from an MBTiles file, or an XYZ template.
#[derive(Debug)]
pub enum Basemap {
    /// An MBTiles file, read by the station.
    MbTiles {
        /// What the page is told.
        info: BasemapInfo,
        /// The file's MIME type (`image/png`, `image/jpeg`, `image/webp`).
        mime: &'static str,
        /// The database (a connection is not shared between threads without a lock).
        db: Mutex<Connection>,
    },
    /// An XYZ template, fetched by the browser.
    Xyz(BasemapInfo),
}

impl Basemap {
    /// Opens an MBTiles file read-only and reads its zoom range, format and attribution.
    pub fn mbtiles(path: &Path) -> Result<Basemap, BasemapError> {
        let open = |source| BasemapError::Open {
            path: path.to_owned(),
            source,
        };
        let db =
            Connection::open_with_flags(path, OpenFlags::SQLITE_OPEN_READ_ONLY).map_err(open)?;
        let not = |reason: String| BasemapError::NotMbTiles {
            path: path.to_owned(),
            reason,
        };
        let zooms: (Option<u8>, Option<u8>) = db
            .query_row(
                "SELECT MIN(zoom_level), MAX(zoom_level) FROM tiles",
                [],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .map_err(|e| not(e.to_string()))?;
        let (Some(min_zoom), Some(max_zoom)) = zooms else {
            return Err(not("it holds no tile".into()));
        };
        let meta = |name: &str| -> Option<String> {
            db.query_row("SELECT value FROM metadata WHERE name = ?1", [name], |r| {
                r.get(0)
            })
            .optional()
            .ok()
            .flatten()
        };
        let mime = match meta("format").as_deref() {
            Some("jpg" | "jpeg") => "image/jpeg",
            Some("webp") => "image/webp",
            _ => "image/png",
        };
        let file_name = path.file_name().map(|n| n.to_string_lossy().into_owned());
        let info = BasemapInfo {
            url: "/tiles/{z}/{x}/{y}".into(),
            name: meta("name").or(file_name).unwrap_or_default(),
            min_zoom,
            max_zoom,
            attribution: meta("attribution"),
        };
        Ok(Basemap::MbTiles {
            info,
            mime,
            db: Mutex::new(db),
        })
    }

    /// An XYZ template such as `http://tiles.local/{z}/{x}/{y}.png`, zooms 0 to 19.
    pub fn xyz(template: &str) -> Result<Basemap, BasemapError> {
        if !["{z}", "{x}", "{y}"].iter().all(|k| template.contains(k)) {
            return Err(BasemapError::Template(template.to_owned()));
        }
        Ok(Basemap::Xyz(BasemapInfo {
            url: template.to_owned(),
            name: template.to_owned(),
            min_zoom: 0,
            max_zoom: 19,
            attribution: None,
        }))
    }

    /// What the page is told.
    pub fn info(&self) -> &BasemapInfo {
        match self {
            Basemap::MbTiles { info, .. } | Basemap::Xyz(info) => info,
        }
    }

    /// The tile at zoom `z`, column `x`, row `y` from the north, and its MIME type; `None`
    /// when the file has none there (or this is a template, served elsewhere).
    pub fn tile(
        &self,
        z: u8,
        x: u32,
        y: u32,
    ) -> Result<Option<(Vec<u8>, &'static str)>, BasemapError> {
        let Basemap::MbTiles { db, mime, .. } = self else {
            return Ok(None);
        };
        let rows = 1u64.checked_shl(u32::from(z)).unwrap_or(0);
        if z > 30 || u64::from(x) >= rows || u64::from(y) >= rows {
            return Ok(None);
        }
        // Below 2^31 (z ≤ 30), so it fits SQLite's integer.
        let tms_row = i64::try_from(rows - 1 - u64::from(y)).unwrap_or(i64::MAX);
        let db = db.lock().unwrap_or_else(|e| e.into_inner());
        let data: Option<Vec<u8>> = db
            .query_row(
                "SELECT tile_data FROM tiles WHERE zoom_level = ?1 AND tile_column = ?2 \
                 AND tile_row = ?3",
                rusqlite::params![z, x, tms_row],
                |r| r.get(0),
            )
            .optional()?;
        Ok(data.map(|d| (d, *mime)))
    }
}
