//! The embedded SQLite store: images, SIFT features, putative matches and
//! verified two-view geometries, written one transaction per image or pair so
//! that an interrupted run leaves only complete records and a rerun resumes.
//!
//! Schema (COLMAP-like; blobs are little-endian):
//!
//! | table | columns |
//! |---|---|
//! | `images` | `image_id` INTEGER PRIMARY KEY, `name` TEXT UNIQUE (file name), `width`, `height` INTEGER, `make`, `model` TEXT, `focal_length_mm`, `focal_length_35mm` REAL, `settings` TEXT (the extraction settings that produced the features), `focal_plane_width_mm` REAL (added to older databases on opening) |
//! | `keypoints` | `image_id` PRIMARY KEY, `rows`, `cols` = 7, `data` BLOB of f32 `x y scale orientation h11 h12 h22` (Parallax pixel convention; `h` the keypoint's shape, `Keypoint::shape`; databases with `cols` = 4 and no shape are read as isotropic) |
//! | `descriptors` | `image_id` PRIMARY KEY, `rows`, `cols` = 128, `data` BLOB of u8 |
//! | `matches` | `pair_id` PRIMARY KEY, `rows`, `cols` = 2, `data` BLOB of u32 feature indices (image 1, image 2) |
//! | `two_view_geometries` | `pair_id` PRIMARY KEY, `rows`, `cols` = 2, `data` BLOB of u32 inlier matches, `config` TEXT, `F`, `E`, `H` BLOB of 9 f64 (row-major), `R` BLOB of 9 f64, `t` BLOB of 3 f64 |
//!
//! `pair_id = 2147483647 * id1 + id2` with `id1 < id2`, as in COLMAP.

use parallax_features::{Features, Keypoint, DESCRIPTOR_SIZE, ISOTROPIC};
use rusqlite::{params, Connection, OptionalExtension};
use std::path::Path;

/// Columns of a keypoint row: `x y scale orientation h11 h12 h22`.
const KEYPOINT_COLS: usize = 7;

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("database {path}: {source}")]
    Sql {
        path: String,
        source: rusqlite::Error,
    },
    #[error("database {path}: corrupt record: {why}")]
    Corrupt { path: String, why: String },
}

/// COLMAP's pair id of two image ids (order-independent).
pub fn pair_id(a: i64, b: i64) -> i64 {
    let (a, b) = if a < b { (a, b) } else { (b, a) };
    2147483647 * a + b
}

/// The two image ids of a pair id (smaller first): the inverse of [`pair_id`].
pub fn pair_ids(pair_id: i64) -> (i64, i64) {
    (pair_id / 2147483647, pair_id % 2147483647)
}

/// A verified two-view geometry as stored.
#[derive(Clone, Debug, PartialEq)]
pub struct TwoViewRecord {
    pub config: String,
    pub inlier_matches: Vec<[u32; 2]>,
    pub f: Option<[f64; 9]>,
    pub e: Option<[f64; 9]>,
    pub h: Option<[f64; 9]>,
    pub r: Option<[f64; 9]>,
    pub t: Option<[f64; 3]>,
}

pub struct Database {
    conn: Connection,
    path: String,
}

fn f64_blob(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn blob_f64<const N: usize>(b: &[u8]) -> Option<[f64; N]> {
    (b.len() == 8 * N).then(|| {
        std::array::from_fn(|i| f64::from_le_bytes(b[8 * i..8 * i + 8].try_into().unwrap()))
    })
}

impl Database {
    /// Opens (creating if needed) the store at `path`.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        let p = path.display().to_string();
        let sql = |source| StoreError::Sql {
            path: p.clone(),
            source,
        };
        let conn = Connection::open(path).map_err(sql)?;
        conn.execute_batch(
            "PRAGMA journal_mode = WAL;
             PRAGMA synchronous = NORMAL;
             CREATE TABLE IF NOT EXISTS images (
                image_id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE, width INTEGER NOT NULL,
                height INTEGER NOT NULL, make TEXT, model TEXT, focal_length_mm REAL,
                focal_length_35mm REAL, settings TEXT NOT NULL);
             CREATE TABLE IF NOT EXISTS keypoints (image_id INTEGER PRIMARY KEY, rows INTEGER NOT NULL,
                cols INTEGER NOT NULL, data BLOB);
             CREATE TABLE IF NOT EXISTS descriptors (image_id INTEGER PRIMARY KEY, rows INTEGER NOT NULL,
                cols INTEGER NOT NULL, data BLOB);
             CREATE TABLE IF NOT EXISTS matches (pair_id INTEGER PRIMARY KEY, rows INTEGER NOT NULL,
                cols INTEGER NOT NULL, data BLOB);
             CREATE TABLE IF NOT EXISTS two_view_geometries (pair_id INTEGER PRIMARY KEY,
                rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB, config TEXT NOT NULL,
                F BLOB, E BLOB, H BLOB, R BLOB, t BLOB);
             CREATE TABLE IF NOT EXISTS frame_tracks (image_id INTEGER PRIMARY KEY,
                rows INTEGER NOT NULL, data BLOB);",
        )
        .map_err(sql)?;
        // Columns added since the first schema, added to older databases.
        let has_column = |name: &str| -> Result<bool, rusqlite::Error> {
            let mut st = conn.prepare("SELECT name FROM pragma_table_info('images')")?;
            let names = st.query_map([], |r| r.get::<_, String>(0))?;
            for n in names {
                if n? == name {
                    return Ok(true);
                }
            }
            Ok(false)
        };
        if !has_column("focal_plane_width_mm").map_err(sql)? {
            conn.execute(
                "ALTER TABLE images ADD COLUMN focal_plane_width_mm REAL",
                [],
            )
            .map_err(sql)?;
        }
        // The file's fingerprint (`file_fingerprint`); NULL in older databases, whose
        // images are extracted again once.
        if !has_column("source").map_err(sql)? {
            conn.execute("ALTER TABLE images ADD COLUMN source TEXT", [])
                .map_err(sql)?;
        }
        Ok(Self { conn, path: p })
    }

    fn sql(&self, source: rusqlite::Error) -> StoreError {
        StoreError::Sql {
            path: self.path.clone(),
            source,
        }
    }

    /// The id of an image by file name, if it has features extracted with `settings`.
    pub fn image_with_features(
        &self,
        name: &str,
        settings: &str,
        source: &str,
    ) -> Result<Option<i64>, StoreError> {
        self.conn
            .query_row(
                "SELECT i.image_id FROM images i JOIN descriptors d ON d.image_id = i.image_id
                 WHERE i.name = ?1 AND i.settings = ?2 AND i.source = ?3",
                params![name, settings, source],
                |r| r.get(0),
            )
            .optional()
            .map_err(|e| self.sql(e))
    }

    /// The first image id not yet used: ids handed out from it in a fixed order make
    /// the database the same whatever order parallel extractions finish in.
    pub fn next_image_id(&self) -> Result<i64, StoreError> {
        self.conn
            .query_row(
                "SELECT COALESCE(MAX(image_id), 0) + 1 FROM images",
                [],
                |r| r.get(0),
            )
            .map_err(|e| self.sql(e))
    }

    /// Stores an image and its features in one transaction (replacing older ones).
    /// An image new to the database gets the id `new_id` when given (the caller
    /// hands them out from [`Self::next_image_id`], each once), else the next free
    /// one; an image already stored keeps its id.
    pub fn put_image_features(
        &mut self,
        new_id: Option<i64>,
        name: &str,
        width: usize,
        height: usize,
        exif: Option<&crate::ExifInfo>,
        settings: &str,
        source: &str,
        features: &Features,
    ) -> Result<i64, StoreError> {
        let path = self.path.clone();
        let sql = |source| StoreError::Sql {
            path: path.clone(),
            source,
        };
        let tx = self.conn.transaction().map_err(sql)?;
        let existing: Option<i64> = tx
            .query_row(
                "SELECT image_id FROM images WHERE name = ?1",
                params![name],
                |r| r.get(0),
            )
            .optional()
            .map_err(sql)?;
        let e = exif.cloned().unwrap_or_default();
        let id = match existing {
            Some(id) => {
                tx.execute(
                    "UPDATE images SET width=?2, height=?3, make=?4, model=?5, focal_length_mm=?6, focal_length_35mm=?7, settings=?8, focal_plane_width_mm=?9, source=?10 WHERE image_id=?1",
                    params![id, width as i64, height as i64, e.make, e.model, e.focal_length_mm, e.focal_length_35mm, settings, e.focal_plane_width_mm, source],
                )
                .map_err(sql)?;
                // Features changed: matches involving this image are stale.
                tx.execute("DELETE FROM matches WHERE pair_id / 2147483647 = ?1 OR pair_id % 2147483647 = ?1", params![id])
                    .map_err(sql)?;
                tx.execute(
                    "DELETE FROM two_view_geometries WHERE pair_id / 2147483647 = ?1 OR pair_id % 2147483647 = ?1",
                    params![id],
                )
                .map_err(sql)?;
                tx.execute("DELETE FROM frame_tracks WHERE image_id = ?1", params![id])
                    .map_err(sql)?;
                id
            }
            None => {
                tx.execute(
                    "INSERT INTO images (image_id, name, width, height, make, model, focal_length_mm, focal_length_35mm, settings, focal_plane_width_mm, source) VALUES (?11,?1,?2,?3,?4,?5,?6,?7,?8,?9,?10)",
                    params![name, width as i64, height as i64, e.make, e.model, e.focal_length_mm, e.focal_length_35mm, settings, e.focal_plane_width_mm, source, new_id],
                )
                .map_err(sql)?;
                tx.last_insert_rowid()
            }
        };
        let kp = keypoint_blob(&features.keypoints);
        tx.execute(
            "INSERT OR REPLACE INTO keypoints (image_id, rows, cols, data) VALUES (?1, ?2, ?3, ?4)",
            params![id, features.len() as i64, KEYPOINT_COLS as i64, kp],
        )
        .map_err(sql)?;
        tx.execute(
            "INSERT OR REPLACE INTO descriptors (image_id, rows, cols, data) VALUES (?1, ?2, 128, ?3)",
            params![
                id,
                (features.descriptors.len() / DESCRIPTOR_SIZE) as i64,
                features.descriptors
            ],
        )
        .map_err(sql)?;
        tx.commit().map_err(sql)?;
        Ok(id)
    }

    /// Appends keypoints with descriptors (a video keyframe's SIFT features) to the
    /// stored keypoints of an image that has no descriptors yet (its tracked
    /// corners), in one transaction; the frame's tracks stay, and its pairs go
    /// (they were verified without these keypoints).
    pub fn add_described_keypoints(
        &mut self,
        image_id: i64,
        added: &Features,
    ) -> Result<(), StoreError> {
        let mut f = self.features(image_id)?;
        if !f.descriptors.is_empty() || added.descriptors.len() != added.len() * DESCRIPTOR_SIZE {
            return Err(StoreError::Corrupt {
                path: self.path.clone(),
                why: format!(
                    "image {image_id}: {} descriptor bytes stored, {} added for {} keypoints; only keypoints without descriptors take described ones",
                    f.descriptors.len(),
                    added.descriptors.len(),
                    added.len()
                ),
            });
        }
        f.keypoints.extend_from_slice(&added.keypoints);
        let path = self.path.clone();
        let sql = |source| StoreError::Sql {
            path: path.clone(),
            source,
        };
        let tx = self.conn.transaction().map_err(sql)?;
        tx.execute(
            "UPDATE keypoints SET rows = ?2, cols = ?3, data = ?4 WHERE image_id = ?1",
            params![
                image_id,
                f.len() as i64,
                KEYPOINT_COLS as i64,
                keypoint_blob(&f.keypoints)
            ],
        )
        .map_err(sql)?;
        tx.execute(
            "UPDATE descriptors SET rows = ?2, data = ?3 WHERE image_id = ?1",
            params![image_id, added.len() as i64, added.descriptors],
        )
        .map_err(sql)?;
        for table in ["matches", "two_view_geometries"] {
            tx.execute(
                &format!("DELETE FROM {table} WHERE pair_id / 2147483647 = ?1 OR pair_id % 2147483647 = ?1"),
                params![image_id],
            )
            .map_err(sql)?;
        }
        tx.commit().map_err(sql)
    }

    /// All images: (id, name, width, height), by id.
    pub fn images(&self) -> Result<Vec<(i64, String, usize, usize)>, StoreError> {
        let mut st = self
            .conn
            .prepare("SELECT image_id, name, width, height FROM images ORDER BY image_id")
            .map_err(|e| self.sql(e))?;
        let rows = st
            .query_map([], |r| {
                Ok((
                    r.get::<_, i64>(0)?,
                    r.get::<_, String>(1)?,
                    r.get::<_, i64>(2)? as usize,
                    r.get::<_, i64>(3)? as usize,
                ))
            })
            .map_err(|e| self.sql(e))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| self.sql(e))?;
        Ok(rows)
    }

    /// Replaces the EXIF fields stored with an image (its features stay).
    pub fn set_exif(&self, image_id: i64, e: &crate::ExifInfo) -> Result<(), StoreError> {
        self.conn
            .execute(
                "UPDATE images SET make=?2, model=?3, focal_length_mm=?4, focal_length_35mm=?5, focal_plane_width_mm=?6 WHERE image_id=?1",
                params![image_id, e.make, e.model, e.focal_length_mm, e.focal_length_35mm, e.focal_plane_width_mm],
            )
            .map_err(|err| self.sql(err))?;
        Ok(())
    }

    /// The EXIF fields stored with an image (empty when it had none).
    pub fn exif(&self, image_id: i64) -> Result<crate::ExifInfo, StoreError> {
        self.conn
            .query_row(
                "SELECT make, model, focal_length_mm, focal_length_35mm, focal_plane_width_mm FROM images WHERE image_id = ?1",
                params![image_id],
                |r| {
                    Ok(crate::ExifInfo {
                        make: r.get(0)?,
                        model: r.get(1)?,
                        focal_length_mm: r.get(2)?,
                        focal_length_35mm: r.get(3)?,
                        focal_plane_width_mm: r.get(4)?,
                    })
                },
            )
            .map_err(|e| self.sql(e))
    }

    /// Number of stored keypoints per image id.
    pub fn keypoint_counts(&self) -> Result<Vec<(i64, usize)>, StoreError> {
        let mut st = self
            .conn
            .prepare("SELECT image_id, rows FROM keypoints ORDER BY image_id")
            .map_err(|e| self.sql(e))?;
        let rows = st
            .query_map([], |r| {
                Ok((r.get::<_, i64>(0)?, r.get::<_, i64>(1)? as usize))
            })
            .map_err(|e| self.sql(e))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| self.sql(e))?;
        Ok(rows)
    }

    /// Every verified pair without its matches: (id1, id2, configuration, inliers), id1 < id2.
    pub fn two_view_summaries(&self) -> Result<Vec<(i64, i64, String, usize)>, StoreError> {
        let mut st = self
            .conn
            .prepare("SELECT pair_id, config, rows FROM two_view_geometries ORDER BY pair_id")
            .map_err(|e| self.sql(e))?;
        let rows = st
            .query_map([], |r| {
                let (a, b) = pair_ids(r.get::<_, i64>(0)?);
                Ok((a, b, r.get::<_, String>(1)?, r.get::<_, i64>(2)? as usize))
            })
            .map_err(|e| self.sql(e))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| self.sql(e))?;
        Ok(rows)
    }

    /// The features of an image.
    pub fn features(&self, image_id: i64) -> Result<Features, StoreError> {
        let corrupt = |why: String| StoreError::Corrupt {
            path: self.path.clone(),
            why,
        };
        let (n, cols, kp): (i64, i64, Vec<u8>) = self
            .conn
            .query_row(
                "SELECT rows, cols, data FROM keypoints WHERE image_id = ?1",
                params![image_id],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
            )
            .map_err(|e| self.sql(e))?;
        let desc: Vec<u8> = self
            .conn
            .query_row(
                "SELECT data FROM descriptors WHERE image_id = ?1",
                params![image_id],
                |r| r.get(0),
            )
            .map_err(|e| self.sql(e))?;
        let n = n as usize;
        // 4 columns: databases written before keypoint shapes were stored.
        let cols = match cols {
            4 => 4,
            c if c == KEYPOINT_COLS as i64 => KEYPOINT_COLS,
            c => {
                return Err(corrupt(format!(
                    "image {image_id}: keypoints have {c} columns, expected 4 or {KEYPOINT_COLS}"
                )))
            }
        };
        // Corners tracked through a video have no descriptors; a keyframe's come
        // after its corners, with its SIFT features.
        if kp.len() != n * cols * 4
            || desc.len() > n * DESCRIPTOR_SIZE
            || !desc.len().is_multiple_of(DESCRIPTOR_SIZE)
        {
            return Err(corrupt(format!(
                "image {image_id}: {n} features but blobs of {} and {} bytes",
                kp.len(),
                desc.len()
            )));
        }
        let f = |i: usize| f32::from_le_bytes(kp[4 * i..4 * i + 4].try_into().unwrap());
        let keypoints = (0..n)
            .map(|i| {
                let r = cols * i;
                Keypoint {
                    x: f(r),
                    y: f(r + 1),
                    scale: f(r + 2),
                    orientation: f(r + 3),
                    response: 0.0,
                    shape: if cols == 4 {
                        ISOTROPIC
                    } else {
                        [f(r + 4), f(r + 5), f(r + 6)]
                    },
                }
            })
            .collect();
        Ok(Features {
            keypoints,
            descriptors: desc,
        })
    }

    /// The images whose keypoints have no descriptors at all (corners tracked
    /// through a video, between keyframes), by name.
    pub fn images_without_descriptors(&self) -> Result<Vec<String>, StoreError> {
        let mut st = self
            .conn
            .prepare(
                "SELECT i.name FROM images i JOIN descriptors d ON d.image_id = i.image_id
                 JOIN keypoints k ON k.image_id = i.image_id
                 WHERE k.rows > 0 AND length(d.data) = 0 ORDER BY i.name",
            )
            .map_err(|e| self.sql(e))?;
        let rows = st
            .query_map([], |r| r.get::<_, String>(0))
            .map_err(|e| self.sql(e))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| self.sql(e))?;
        Ok(rows)
    }

    /// How many of an image's keypoints have descriptors (0 if it is not stored).
    pub fn descriptor_count(&self, image_id: i64) -> Result<usize, StoreError> {
        let n: Option<i64> = self
            .conn
            .query_row(
                "SELECT length(data) FROM descriptors WHERE image_id = ?1",
                params![image_id],
                |r| r.get(0),
            )
            .optional()
            .map_err(|e| self.sql(e))?;
        Ok(n.unwrap_or(0) as usize / DESCRIPTOR_SIZE)
    }

    /// Stores the track of each keypoint of a video frame (`parallax reconstruct
    /// --video`), replacing older ones.
    pub fn put_frame_tracks(&mut self, image_id: i64, tracks: &[u32]) -> Result<(), StoreError> {
        let data: Vec<u8> = tracks.iter().flat_map(|t| t.to_le_bytes()).collect();
        self.conn
            .execute(
                "INSERT OR REPLACE INTO frame_tracks (image_id, rows, data) VALUES (?1, ?2, ?3)",
                params![image_id, tracks.len() as i64, data],
            )
            .map(|_| ())
            .map_err(|e| self.sql(e))
    }

    /// The track of each tracked corner of a video frame (its first keypoints), if
    /// stored, and only while the frame has at least that many keypoints.
    pub fn frame_tracks(&self, image_id: i64) -> Result<Option<Vec<u32>>, StoreError> {
        let row: Option<(i64, Vec<u8>)> = self
            .conn
            .query_row(
                "SELECT t.rows, t.data FROM frame_tracks t JOIN keypoints k ON k.image_id = t.image_id
                 WHERE t.image_id = ?1 AND k.rows >= t.rows",
                params![image_id],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()
            .map_err(|e| self.sql(e))?;
        Ok(row.and_then(|(n, data)| {
            (data.len() == 4 * n as usize).then(|| {
                data.chunks_exact(4)
                    .map(|c| u32::from_le_bytes(c.try_into().unwrap()))
                    .collect()
            })
        }))
    }

    /// True when the pair has been matched and verified already.
    pub fn has_two_view(&self, id1: i64, id2: i64) -> Result<bool, StoreError> {
        let n: i64 = self
            .conn
            .query_row(
                "SELECT COUNT(*) FROM two_view_geometries WHERE pair_id = ?1",
                params![pair_id(id1, id2)],
                |r| r.get(0),
            )
            .map_err(|e| self.sql(e))?;
        Ok(n > 0)
    }

    /// Stores putative matches and the verified geometry of a pair in one transaction.
    /// Indices are (feature in the lower image id, feature in the higher).
    pub fn put_pair(
        &mut self,
        id1: i64,
        id2: i64,
        matches: &[[u32; 2]],
        geom: &TwoViewRecord,
    ) -> Result<(), StoreError> {
        let path = self.path.clone();
        let sql = |source| StoreError::Sql {
            path: path.clone(),
            source,
        };
        let swap = id1 > id2;
        let flip = |m: &[[u32; 2]]| -> Vec<u8> {
            m.iter()
                .flat_map(|p| {
                    let p = if swap { [p[1], p[0]] } else { *p };
                    p.into_iter().flat_map(|v| v.to_le_bytes())
                })
                .collect()
        };
        let pid = pair_id(id1, id2);
        let tx = self.conn.transaction().map_err(sql)?;
        tx.execute(
            "INSERT OR REPLACE INTO matches (pair_id, rows, cols, data) VALUES (?1, ?2, 2, ?3)",
            params![pid, matches.len() as i64, flip(matches)],
        )
        .map_err(sql)?;
        tx.execute(
            "INSERT OR REPLACE INTO two_view_geometries (pair_id, rows, cols, data, config, F, E, H, R, t) VALUES (?1, ?2, 2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
            params![
                pid,
                geom.inlier_matches.len() as i64,
                flip(&geom.inlier_matches),
                geom.config,
                geom.f.map(|v| f64_blob(&v)),
                geom.e.map(|v| f64_blob(&v)),
                geom.h.map(|v| f64_blob(&v)),
                geom.r.map(|v| f64_blob(&v)),
                geom.t.map(|v| f64_blob(&v)),
            ],
        )
        .map_err(sql)?;
        tx.commit().map_err(sql)
    }

    /// The verified geometry of a pair, with matches as (feature in id1, feature in id2).
    /// F, E, H, R and t are as [`Database::put_pair`] was given them, for its image
    /// order: read a pair in the order it was written (the tools here both write
    /// and read in name order, `x2ᵀ F x1 = 0` with image 1 the first by name).
    pub fn two_view(&self, id1: i64, id2: i64) -> Result<Option<TwoViewRecord>, StoreError> {
        let row = self
            .conn
            .query_row(
                "SELECT data, config, F, E, H, R, t FROM two_view_geometries WHERE pair_id = ?1",
                params![pair_id(id1, id2)],
                |r| {
                    Ok((
                        r.get::<_, Vec<u8>>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, Option<Vec<u8>>>(2)?,
                        r.get::<_, Option<Vec<u8>>>(3)?,
                        r.get::<_, Option<Vec<u8>>>(4)?,
                        r.get::<_, Option<Vec<u8>>>(5)?,
                        r.get::<_, Option<Vec<u8>>>(6)?,
                    ))
                },
            )
            .optional()
            .map_err(|e| self.sql(e))?;
        let Some((data, config, f, e, h, r, t)) = row else {
            return Ok(None);
        };
        let swap = id1 > id2;
        let inlier_matches = data
            .chunks_exact(8)
            .map(|c| {
                let a = u32::from_le_bytes(c[..4].try_into().unwrap());
                let b = u32::from_le_bytes(c[4..].try_into().unwrap());
                if swap {
                    [b, a]
                } else {
                    [a, b]
                }
            })
            .collect();
        Ok(Some(TwoViewRecord {
            config,
            inlier_matches,
            f: f.as_deref().and_then(blob_f64),
            e: e.as_deref().and_then(blob_f64),
            h: h.as_deref().and_then(blob_f64),
            r: r.as_deref().and_then(blob_f64),
            t: t.as_deref().and_then(blob_f64),
        }))
    }
}

/// Keypoints as stored: [`KEYPOINT_COLS`] little-endian `f32` per keypoint.
fn keypoint_blob(keypoints: &[Keypoint]) -> Vec<u8> {
    keypoints
        .iter()
        .flat_map(|k| {
            [
                k.x,
                k.y,
                k.scale,
                k.orientation,
                k.shape[0],
                k.shape[1],
                k.shape[2],
            ]
            .into_iter()
            .flat_map(|v| v.to_le_bytes())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `n` copies of one keypoint of shape `shape`.
    fn keypoints(n: usize, shape: [f32; 3]) -> Vec<Keypoint> {
        vec![
            Keypoint {
                x: 1.5,
                y: 2.5,
                scale: 3.0,
                orientation: 0.5,
                response: 0.0,
                shape,
            };
            n
        ]
    }

    #[test]
    fn new_images_take_the_ids_handed_out_whatever_order_they_are_stored_in() {
        let dir = tempfile::tempdir().unwrap();
        let feats = Features {
            keypoints: keypoints(2, [1.0, 0.0, 1.0]),
            descriptors: vec![7; 2 * 128],
        };
        let mut db = Database::open(&dir.path().join("db.sqlite")).unwrap();
        assert_eq!(db.next_image_id().unwrap(), 1);
        let first = db.next_image_id().unwrap();
        // Stored in the order extractions might finish: c, a, b.
        for (k, name) in [(2, "c.jpg"), (0, "a.jpg"), (1, "b.jpg")] {
            let id = (db.put_image_features(Some(first + k), name, 8, 8, None, "s", "f", &feats))
                .unwrap();
            assert_eq!(id, first + k);
        }
        assert_eq!(db.image_with_features("a.jpg", "s", "f").unwrap(), Some(1));
        assert_eq!(db.image_with_features("c.jpg", "s", "f").unwrap(), Some(3));
        // A stored image keeps its id under new settings; the next free id follows.
        let again = db.put_image_features(Some(9), "b.jpg", 8, 8, None, "t", "f", &feats);
        assert_eq!(again.unwrap(), 2);
        assert_eq!(db.next_image_id().unwrap(), 4);
        assert_eq!(
            db.put_image_features(None, "d.jpg", 8, 8, None, "s", "f", &feats)
                .unwrap(),
            4
        );
    }

    #[test]
    fn round_trip_and_resume() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("db.sqlite");
        let feats = Features {
            keypoints: keypoints(3, [1.25, 0.5, 1.0]),
            descriptors: (0..3 * 128).map(|i| (i % 251) as u8).collect(),
        };
        let (a, b);
        {
            let mut db = Database::open(&path).unwrap();
            a = db
                .put_image_features(None, "a.jpg", 640, 480, None, "s1", "f1", &feats)
                .unwrap();
            b = db
                .put_image_features(None, "b.jpg", 640, 480, None, "s1", "f2", &feats)
                .unwrap();
            let rec = TwoViewRecord {
                config: "calibrated".into(),
                inlier_matches: vec![[0, 2], [1, 1]],
                f: Some([1.0; 9]),
                e: None,
                h: None,
                r: None,
                t: Some([0.0, 0.0, 1.0]),
            };
            db.put_pair(b, a, &[[0, 2], [1, 1], [2, 0]], &rec).unwrap();
        }
        let db = Database::open(&path).unwrap();
        assert_eq!(
            db.image_with_features("a.jpg", "s1", "f1").unwrap(),
            Some(a)
        );
        assert_eq!(db.image_with_features("a.jpg", "s2", "f1").unwrap(), None);
        // The same name with other content (another fingerprint) is not reused.
        assert_eq!(db.image_with_features("a.jpg", "s1", "f9").unwrap(), None);
        assert_eq!(
            db.features(a).unwrap(),
            Features {
                keypoints: feats.keypoints.clone(),
                descriptors: feats.descriptors.clone()
            }
        );
        assert!(db.has_two_view(a, b).unwrap());
        let r = db.two_view(b, a).unwrap().unwrap();
        assert_eq!(r.inlier_matches, vec![[0, 2], [1, 1]]);
        let r2 = db.two_view(a, b).unwrap().unwrap();
        assert_eq!(r2.inlier_matches, vec![[2, 0], [1, 1]]);
        assert_eq!(r.t, Some([0.0, 0.0, 1.0]));
        assert_eq!(db.images().unwrap().len(), 2);
    }

    /// Video frames: corners without descriptors, and a keyframe's corners followed
    /// by SIFT features with descriptors. Both round-trip with their tracks, and
    /// only the frame without any descriptor is listed as such.
    #[test]
    fn video_frames_and_keyframes_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let mut db = Database::open(&dir.path().join("db.sqlite")).unwrap();
        let corners = Features {
            keypoints: keypoints(4, ISOTROPIC),
            descriptors: Vec::new(),
        };
        let keyframe = Features {
            keypoints: keypoints(6, ISOTROPIC),
            descriptors: (0..2 * 128).map(|i| (i % 7) as u8).collect(),
        };
        let a = (db.put_image_features(None, "f0.png", 64, 48, None, "v", "x", &corners)).unwrap();
        let k = (db.put_image_features(None, "f1.png", 64, 48, None, "v", "y", &corners)).unwrap();
        db.put_frame_tracks(a, &[0, 1, 2, 3]).unwrap();
        db.put_frame_tracks(k, &[1, 2, 3, 5]).unwrap();
        let rec = TwoViewRecord {
            config: "uncalibrated".into(),
            inlier_matches: vec![[0, 0]],
            f: None,
            e: None,
            h: None,
            r: None,
            t: None,
        };
        db.put_pair(a, k, &[[0, 0]], &rec).unwrap();
        // The keyframe's SIFT features after its corners; its pair goes, its
        // tracks and settings stay.
        let sift = Features {
            keypoints: keyframe.keypoints[4..].to_vec(),
            descriptors: keyframe.descriptors.clone(),
        };
        db.add_described_keypoints(k, &sift).unwrap();
        assert!(!db.has_two_view(a, k).unwrap());
        assert_eq!(db.image_with_features("f1.png", "v", "y").unwrap(), Some(k));
        // Only once: the keyframe has descriptors now.
        assert!(db.add_described_keypoints(k, &sift).is_err());
        assert_eq!(db.features(a).unwrap(), corners);
        let back = db.features(k).unwrap();
        assert_eq!(back, keyframe);
        assert_eq!(back.described_from(), 4);
        assert_eq!(back.described().len(), 2);
        assert_eq!(db.descriptor_count(k).unwrap(), 2);
        assert_eq!(db.descriptor_count(a).unwrap(), 0);
        assert_eq!(db.frame_tracks(k).unwrap(), Some(vec![1, 2, 3, 5]));
        assert_eq!(db.images_without_descriptors().unwrap(), ["f0.png"]);
        // More tracks than keypoints: not this frame's tracks.
        db.put_frame_tracks(a, &[0, 1, 2, 3, 4]).unwrap();
        assert_eq!(db.frame_tracks(a).unwrap(), None);
    }

    /// A database of the first schema (no `focal_plane_width_mm`) gains the column
    /// on opening and keeps its images; EXIF fields round-trip.
    #[test]
    fn older_schema_gains_the_focal_plane_column() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("db.sqlite");
        {
            let conn = Connection::open(&path).unwrap();
            conn.execute_batch(
                "CREATE TABLE images (image_id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE,
                    width INTEGER NOT NULL, height INTEGER NOT NULL, make TEXT, model TEXT,
                    focal_length_mm REAL, focal_length_35mm REAL, settings TEXT NOT NULL);
                 INSERT INTO images (name, width, height, make, focal_length_mm, settings)
                    VALUES ('old.jpg', 640, 480, 'Acme', 4.2, 's1');",
            )
            .unwrap();
        }
        let mut db = Database::open(&path).unwrap();
        let old = db.exif(1).unwrap();
        assert_eq!(old.make.as_deref(), Some("Acme"));
        assert_eq!(old.focal_length_mm, Some(4.2));
        assert_eq!(old.focal_plane_width_mm, None);
        let mended = crate::ExifInfo {
            focal_plane_width_mm: Some(6.4),
            ..old.clone()
        };
        db.set_exif(1, &mended).unwrap();
        assert_eq!(db.exif(1).unwrap(), mended);
        let e = crate::ExifInfo {
            make: Some("Acme".into()),
            model: Some("Cam 2".into()),
            focal_length_mm: Some(24.0),
            focal_length_35mm: None,
            focal_plane_width_mm: Some(23.5),
        };
        let feats = Features {
            keypoints: keypoints(1, [1.0, 0.0, 1.0]),
            descriptors: vec![1; 128],
        };
        let id = db
            .put_image_features(None, "new.jpg", 640, 480, Some(&e), "s1", "f3", &feats)
            .unwrap();
        drop(db);
        let db = Database::open(&path).unwrap();
        assert_eq!(db.exif(id).unwrap(), e);
    }

    /// Keypoints written without shapes (4 columns, before shapes were stored) read
    /// as isotropic; any other column count is a clear error.
    #[test]
    fn reads_keypoints_without_shapes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("db.sqlite");
        let feats = Features {
            keypoints: keypoints(2, [2.0, 0.0, 0.5]),
            descriptors: vec![7; 2 * 128],
        };
        let mut db = Database::open(&path).unwrap();
        let a = db
            .put_image_features(None, "a.jpg", 640, 480, None, "s1", "f1", &feats)
            .unwrap();
        let old: Vec<u8> = [1.5f32, 2.5, 3.0, 0.5]
            .repeat(2)
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let set = |cols: i64, data: &[u8]| {
            db.conn
                .execute(
                    "UPDATE keypoints SET cols = ?1, data = ?2 WHERE image_id = ?3",
                    params![cols, data, a],
                )
                .unwrap();
        };
        set(4, &old);
        let f = db.features(a).unwrap();
        assert_eq!(f.keypoints.len(), 2);
        assert_eq!(f.keypoints[1].scale, 3.0);
        assert_eq!(f.keypoints[1].shape, ISOTROPIC);
        set(5, &old);
        let err = db.features(a).unwrap_err().to_string();
        assert!(err.contains("5 columns"), "{err}");
    }
}
