//! Files of named tensors with string metadata, in the safetensors format
//! (readable with `safetensors.numpy.load_file` or PyTorch): the learner's
//! checkpoints and the replay's snapshots are such files.
//!
//! Writes are durable and atomic: the bytes go to a temporary file beside
//! the target, which is fsynced, renamed into place, and the folder fsynced,
//! so a process or machine that dies while writing leaves the previous file
//! whole, and a file that was renamed into place survives a power cut.
//!
//! Every file carries a CRC-32C of its tensors and metadata (the metadata
//! key [`CHECKSUM`]), checked on every read: a bit flipped on disk, or a
//! counter edited by hand, is refused by name instead of trusted. Files
//! written before checksums existed have none and are read as before.

use anyhow::{Context, Result};
use safetensors::tensor::TensorView;
use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

pub use safetensors::tensor::Dtype;

/// One tensor to write: its name, element type, shape and little-endian bytes.
pub struct Part {
    pub name: String,
    pub dtype: Dtype,
    pub shape: Vec<usize>,
    pub bytes: Vec<u8>,
}

impl Part {
    pub fn f32s(name: &str, v: &[f32]) -> Part {
        Self::flat(
            name,
            Dtype::F32,
            v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        )
    }

    pub fn f64s(name: &str, v: &[f64]) -> Part {
        Self::flat(
            name,
            Dtype::F64,
            v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        )
    }

    pub fn u32s(name: &str, v: &[u32]) -> Part {
        Self::flat(
            name,
            Dtype::U32,
            v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        )
    }

    pub fn raw(name: &str, v: Vec<u8>) -> Part {
        Self::flat(name, Dtype::U8, v)
    }

    fn flat(name: &str, dtype: Dtype, bytes: Vec<u8>) -> Part {
        let n = bytes.len() * 8 / dtype.bitsize();
        Part {
            name: name.to_string(),
            dtype,
            shape: vec![n],
            bytes,
        }
    }

    /// The same elements seen as rows of `cols` (a 2-D tensor), so that a
    /// reader gets e.g. one observation per row.
    pub fn rows(mut self, cols: usize) -> Part {
        let n: usize = self.shape.iter().product();
        if cols > 0 && n.is_multiple_of(cols) {
            self.shape = vec![n / cols, cols];
        }
        self
    }
}

/// The metadata key of a file's checksum.
pub const CHECKSUM: &str = "crc32c";

/// CRC-32C over the tensors (by name: name, type, shape, bytes) and the
/// metadata other than the checksum (by key), so it does not depend on
/// where safetensors lays the tensors out.
fn checksum<'a>(
    tensors: impl IntoIterator<Item = (&'a str, Dtype, &'a [usize], &'a [u8])>,
    meta: &HashMap<String, String>,
) -> u32 {
    let mut tensors: Vec<_> = tensors.into_iter().collect();
    tensors.sort_by_key(|t| t.0);
    let mut crc = 0;
    for (name, dtype, shape, bytes) in tensors {
        crc = crc32c::crc32c_append(crc, name.as_bytes());
        crc = crc32c::crc32c_append(crc, format!("\0{dtype:?}\0").as_bytes());
        for d in shape {
            crc = crc32c::crc32c_append(crc, &(*d as u64).to_le_bytes());
        }
        crc = crc32c::crc32c_append(crc, bytes);
    }
    let mut keys: Vec<&String> = meta.keys().filter(|k| *k != CHECKSUM).collect();
    keys.sort();
    for k in keys {
        crc = crc32c::crc32c_append(crc, format!("{k}\0{}\0", meta[k]).as_bytes());
    }
    crc
}

/// The bytes of a safetensors file holding `parts` and `meta`, with its checksum.
pub fn encode(parts: &[Part], mut meta: HashMap<String, String>) -> Result<Vec<u8>> {
    let crc = checksum(
        parts.iter().map(|p| {
            (
                p.name.as_str(),
                p.dtype,
                p.shape.as_slice(),
                p.bytes.as_slice(),
            )
        }),
        &meta,
    );
    meta.insert(CHECKSUM.to_string(), format!("{crc:08x}"));
    let views: Vec<(&str, TensorView)> = parts
        .iter()
        .map(|p| TensorView::new(p.dtype, p.shape.clone(), &p.bytes).map(|v| (p.name.as_str(), v)))
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    safetensors::serialize(views, Some(meta)).map_err(|e| anyhow::anyhow!("{e:?}"))
}

/// The bytes of the file `bytes` with its metadata changed by `edit` and its
/// checksum made anew: how a file edited by hand, or forged by someone who
/// knows the format, looks. The checksum catches damage, not intent: what
/// such a file claims is checked by its reader against what can be true.
pub fn rewrite_meta(
    bytes: &[u8],
    edit: impl FnOnce(&mut HashMap<String, String>),
) -> Result<Vec<u8>> {
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| anyhow::anyhow!("not a safetensors file: {e:?}"))?;
    let mut meta = header.metadata().clone().unwrap_or_default();
    let st = safetensors::SafeTensors::deserialize(bytes)
        .map_err(|e| anyhow::anyhow!("damaged: {e:?}"))?;
    let parts: Vec<Part> = st
        .tensors()
        .into_iter()
        .map(|(name, t)| Part {
            name,
            dtype: t.dtype(),
            shape: t.shape().to_vec(),
            bytes: t.data().to_vec(),
        })
        .collect();
    edit(&mut meta);
    encode(&parts, meta)
}

/// Writes `bytes` to `path` durably and atomically (see the module's notes).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_durably(path, bytes, false)
}

/// Where [`write_keeping_previous`] keeps the copy before the newest:
/// `replay.safetensors` -> `replay.prev.safetensors`.
pub fn previous_of(path: &Path) -> std::path::PathBuf {
    let stem = path.file_stem().unwrap_or_default().to_string_lossy();
    match path.extension() {
        Some(ext) => path.with_file_name(format!("{stem}.prev.{}", ext.to_string_lossy())),
        None => path.with_file_name(format!("{stem}.prev")),
    }
}

/// As [`write_atomic`], and the file it replaces stays whole beside it as
/// [`previous_of`] `path`: the last good copy to go back to when the newest
/// turns out damaged. `path` itself is never missing on the way (the old
/// one is hard-linked, not moved).
pub fn write_keeping_previous(path: &Path, bytes: &[u8]) -> Result<()> {
    write_durably(path, bytes, true)
}

fn write_durably(path: &Path, bytes: &[u8], keep_previous: bool) -> Result<()> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty());
    if let Some(dir) = dir {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let tmp = path.with_extension("tmp");
    let written = (|| -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()
    })();
    if let Err(e) = written {
        // A full disk leaves no half file beside the good one.
        let _ = std::fs::remove_file(&tmp);
        return Err(e).with_context(|| format!("cannot write {}", tmp.display()));
    }
    if keep_previous && path.exists() {
        let prev = previous_of(path);
        let _ = std::fs::remove_file(&prev);
        // A link costs no copy; a filesystem without links gets a copy.
        std::fs::hard_link(path, &prev)
            .or_else(|_| std::fs::copy(path, &prev).map(|_| ()))
            .with_context(|| format!("cannot keep {} as {}", path.display(), prev.display()))?;
    }
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
    if let Some(dir) = dir {
        // The rename itself is durable once the folder is synced.
        std::fs::File::open(dir)
            .and_then(|d| d.sync_all())
            .with_context(|| format!("cannot sync {}", dir.display()))?;
    }
    Ok(())
}

/// Encodes and writes in one go.
pub fn save(path: &Path, parts: &[Part], meta: HashMap<String, String>) -> Result<()> {
    write_atomic(path, &encode(parts, meta)?)
}

/// A safetensors file read whole, with errors that name it. Its header is
/// parsed once, on opening: every tensor's type and place in the bytes.
pub struct TensorFile {
    data: Vec<u8>,
    meta: HashMap<String, String>,
    tensors: HashMap<String, (Dtype, std::ops::Range<usize>)>,
    path: std::path::PathBuf,
}

impl TensorFile {
    pub fn open(path: &Path) -> Result<TensorFile> {
        let data =
            std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        Self::from_bytes(path, data)
    }

    pub fn from_bytes(path: &Path, data: Vec<u8>) -> Result<TensorFile> {
        let (_, meta) = safetensors::SafeTensors::read_metadata(&data)
            .map_err(|e| anyhow::anyhow!("{} is not a safetensors file: {e:?}", path.display()))?;
        let meta = meta.metadata().clone().unwrap_or_default();
        // Checks every tensor's extent, so later reads cannot fail on it.
        let st = safetensors::SafeTensors::deserialize(&data)
            .map_err(|e| anyhow::anyhow!("{} is damaged: {e:?}", path.display()))?;
        if let Some(written) = meta.get(CHECKSUM) {
            let read = checksum(
                st.tensors()
                    .iter()
                    .map(|(n, t)| (n.as_str(), t.dtype(), t.shape(), t.data())),
                &meta,
            );
            if *written != format!("{read:08x}") {
                anyhow::bail!(
                    "{} is damaged: its checksum is {written}, its contents give {read:08x}",
                    path.display()
                );
            }
        }
        let tensors = st
            .tensors()
            .into_iter()
            .map(|(name, t)| {
                let start = t.data().as_ptr() as usize - data.as_ptr() as usize;
                (name, (t.dtype(), start..start + t.data().len()))
            })
            .collect();
        Ok(TensorFile {
            data,
            meta,
            tensors,
            path: path.to_path_buf(),
        })
    }

    pub fn meta(&self, k: &str) -> Result<&str> {
        self.meta
            .get(k)
            .map(String::as_str)
            .ok_or_else(|| anyhow::anyhow!("{} lacks metadata {k:?}", self.path.display()))
    }

    pub fn num(&self, k: &str) -> Result<u64> {
        self.meta(k)?
            .parse()
            .with_context(|| format!("metadata {k} of {}", self.path.display()))
    }

    pub fn real(&self, k: &str) -> Result<f64> {
        self.meta(k)?
            .parse()
            .with_context(|| format!("metadata {k} of {}", self.path.display()))
    }

    /// A tensor's bytes, checked to be of `dtype`; `None` when it is absent.
    pub fn bytes_opt(&self, name: &str, dtype: Dtype) -> Result<Option<&[u8]>> {
        let Some((found, range)) = self.tensors.get(name) else {
            return Ok(None);
        };
        if *found != dtype {
            anyhow::bail!(
                "tensor {name:?} of {} is {found:?}, not {dtype:?}",
                self.path.display()
            );
        }
        Ok(Some(&self.data[range.clone()]))
    }

    pub fn bytes(&self, name: &str, dtype: Dtype) -> Result<&[u8]> {
        self.bytes_opt(name, dtype)?
            .ok_or_else(|| anyhow::anyhow!("{} has no tensor {name:?}", self.path.display()))
    }

    pub fn f32s(&self, name: &str) -> Result<Vec<f32>> {
        Ok(self
            .bytes(name, Dtype::F32)?
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect())
    }

    pub fn f64s(&self, name: &str) -> Result<Vec<f64>> {
        Ok(self
            .bytes(name, Dtype::F64)?
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")))
            .collect())
    }

    pub fn u32s(&self, name: &str) -> Result<Vec<u32>> {
        Ok(self
            .bytes(name, Dtype::U32)?
            .chunks_exact(4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tensors_and_metadata_read_back_and_a_damaged_file_is_refused() {
        let dir = std::env::temp_dir().join(format!("hs-tensorfile-{}", std::process::id()));
        let path = dir.join("t.safetensors");
        let meta = HashMap::from([("n".to_string(), "7".to_string())]);
        let parts = [
            Part::f32s("a", &[1.0, 2.0, 3.0, 4.0]).rows(2),
            Part::f64s("b", &[0.5]),
            Part::u32s("c", &[9, 10]),
            Part::raw("d", vec![1, 2, 3]),
        ];
        save(&path, &parts, meta).unwrap();
        assert!(!path.with_extension("tmp").exists());
        let f = TensorFile::open(&path).unwrap();
        assert_eq!(f.num("n").unwrap(), 7);
        assert!(f.num("m").unwrap_err().to_string().contains("\"m\""));
        assert_eq!(f.f32s("a").unwrap(), [1.0, 2.0, 3.0, 4.0]);
        assert_eq!(f.f64s("b").unwrap(), [0.5]);
        assert_eq!(f.u32s("c").unwrap(), [9, 10]);
        assert_eq!(f.bytes("d", Dtype::U8).unwrap(), [1, 2, 3]);
        assert!(f.f32s("b").is_err(), "wrong dtype");
        assert!(f.bytes_opt("e", Dtype::U8).unwrap().is_none());
        let st_data = std::fs::read(&path).unwrap();
        let st = safetensors::SafeTensors::deserialize(&st_data).unwrap();
        assert_eq!(st.tensor("a").unwrap().shape(), &[2, 2]);
        // Cut short, as a disk fault would leave it.
        std::fs::write(&path, &st_data[..st_data.len() - 3]).unwrap();
        assert!(TensorFile::open(&path).is_err());
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_flipped_bit_or_an_edited_counter_is_refused_by_the_checksum() {
        let meta = HashMap::from([("n".to_string(), "7".to_string())]);
        let bytes = encode(&[Part::f32s("a", &[1.0, 2.0, 3.0])], meta).unwrap();
        let path = Path::new("t.safetensors");
        assert!(TensorFile::from_bytes(path, bytes.clone()).is_ok());
        let mut flipped = bytes.clone();
        *flipped.last_mut().unwrap() ^= 0x10;
        let e = TensorFile::from_bytes(path, flipped).err().unwrap();
        assert!(format!("{e:#}").contains("t.safetensors is damaged: its checksum"));
        // A counter edited in place (same length, so the header still parses).
        let mut edited = bytes.clone();
        let at = edited
            .windows(7)
            .position(|w| w == b"\"n\":\"7\"")
            .expect("the counter in the header");
        edited[at + 5] = b'9';
        let e = TensorFile::from_bytes(path, edited).err().unwrap();
        assert!(format!("{e:#}").contains("checksum"));
        // Rewritten with a new checksum, it reads: its reader must judge it.
        let forged = rewrite_meta(&bytes, |m| {
            m.insert("n".into(), "9".into());
        })
        .unwrap();
        assert_eq!(
            TensorFile::from_bytes(path, forged)
                .unwrap()
                .num("n")
                .unwrap(),
            9
        );
        // A file from before checksums is read as before.
        let views = [(
            "a",
            TensorView::new(Dtype::F32, vec![1], &[0, 0, 128, 63]).unwrap(),
        )];
        let old = safetensors::serialize(views, None).unwrap();
        assert_eq!(
            TensorFile::from_bytes(path, old)
                .unwrap()
                .f32s("a")
                .unwrap(),
            [1.0]
        );
    }

    #[test]
    fn the_copy_before_the_newest_is_kept_whole() {
        let dir = std::env::temp_dir().join(format!("hs-prev-{}", std::process::id()));
        let path = dir.join("replay.safetensors");
        write_keeping_previous(&path, b"one").unwrap();
        assert!(!previous_of(&path).exists());
        write_keeping_previous(&path, b"two").unwrap();
        write_keeping_previous(&path, b"three").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"three");
        assert_eq!(previous_of(&path), dir.join("replay.prev.safetensors"));
        assert_eq!(std::fs::read(previous_of(&path)).unwrap(), b"two");
        std::fs::remove_dir_all(dir).unwrap();
    }
}
