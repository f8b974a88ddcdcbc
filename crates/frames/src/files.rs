//! The bounded reads, atomic writes and PNG encoders and decoders that every dataset reader
//! shares (limits included), so that each file kind is read and written one way.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// The longest side of an image that is decoded, in pixels.
///
/// YCB-Video's frames are 640×480 and the largest camera frames in common use are 8K
/// (7680×4320), so only a damaged or hostile header claims more than 2¹⁴.
pub const MAX_IMAGE_SIDE_PX: u32 = 16384;

/// The most bytes an image may decode to (the `image` crate's default allocation limit).
///
/// An 8K RGBA image with 16-bit channels decodes to 265 MB; a 640×480 RGBA frame to 1.2 MB.
pub const MAX_IMAGE_DECODED_BYTES: u64 = 512 << 20;

/// The longest image file read: the decoded limit plus an eighth.
///
/// A PNG stored without compression adds one filter byte per row and 12 bytes per chunk to its
/// pixels, and a JPEG is always smaller than its pixels, so no decodable image is longer.
pub const MAX_IMAGE_FILE_BYTES: u64 = MAX_IMAGE_DECODED_BYTES + (MAX_IMAGE_DECODED_BYTES >> 3);

/// Why [`read_at_most`] failed.
#[derive(Debug)]
pub enum BoundedReadError {
    /// The file could not be opened or read.
    Io(std::io::Error),
    /// The file holds more than the limit.
    TooLarge,
}

/// Reads a whole file of at most `limit_bytes`; a longer one is refused without reading past
/// the limit, so a link to an endless stream (`/dev/zero`) costs `limit_bytes` and no more.
/// The one bounded read of the dataset crates; each maps the error into its own type.
pub fn read_at_most(
    path: &Path,
    limit_bytes: u64,
) -> std::result::Result<Vec<u8>, BoundedReadError> {
    let file = std::fs::File::open(path).map_err(BoundedReadError::Io)?;
    // A regular file's length refuses it unread, or sizes the buffer once; a stream's (0) lets
    // the buffer grow as it is read, up to one byte past the limit.
    let expected = match file.metadata() {
        Ok(m) if m.is_file() => m.len(),
        _ => 0,
    };
    if expected > limit_bytes {
        return Err(BoundedReadError::TooLarge);
    }
    let mut bytes = Vec::with_capacity(usize::try_from(expected).unwrap_or(0).saturating_add(1));
    file.take(limit_bytes.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(BoundedReadError::Io)?;
    if bytes.len() as u64 > limit_bytes {
        return Err(BoundedReadError::TooLarge);
    }
    Ok(bytes)
}

/// [`read_at_most`] with this crate's errors; `what` names the kind of file (`a meta file`).
pub fn read_limited(path: &Path, limit_bytes: u64, what: &'static str) -> Result<Vec<u8>> {
    read_at_most(path, limit_bytes).map_err(|e| match e {
        BoundedReadError::Io(e) => Error::io(path, e),
        BoundedReadError::TooLarge => Error::FileTooLarge {
            path: path.to_path_buf(),
            limit_bytes,
            what,
        },
    })
}

/// Whether an optional file is there: `Ok(false)` when nothing is at `path`, `Ok(true)` for a
/// regular file or a link to one. Anything else found there (a folder, a FIFO, a device such as
/// `/dev/zero`, a link to nothing) is an error naming the path, never taken for an absent file;
/// nothing is opened, so a FIFO without a writer cannot block the caller.
pub fn optional_file_is_present(path: &Path) -> Result<bool> {
    let not_regular = |found: &'static str| Error::NotRegularFile {
        path: path.to_path_buf(),
        found,
    };
    match std::fs::metadata(path) {
        Ok(m) if m.is_file() => Ok(true),
        Ok(m) => Err(not_regular(kind_of_file(&m.file_type()))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            // `metadata` follows links, so a link whose target is missing looks absent too.
            match std::fs::symlink_metadata(path) {
                Ok(_) => Err(not_regular("a symbolic link to nothing")),
                Err(_) => Ok(false),
            }
        }
        Err(e) => Err(Error::io(path, e)),
    }
}

/// What a path that is not a regular file holds, as a noun phrase.
fn kind_of_file(file_type: &std::fs::FileType) -> &'static str {
    if file_type.is_dir() {
        return "a folder";
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if file_type.is_fifo() {
            return "a FIFO";
        }
        if file_type.is_char_device() {
            return "a character device";
        }
        if file_type.is_block_device() {
            return "a block device";
        }
        if file_type.is_socket() {
            return "a socket";
        }
    }
    "a special file"
}

/// [`read_limited`] for a UTF-8 text file.
pub fn read_text_limited(path: &Path, limit_bytes: u64, what: &'static str) -> Result<String> {
    String::from_utf8(read_limited(path, limit_bytes, what)?).map_err(|_| {
        Error::io(
            path,
            std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                "stream did not contain valid UTF-8",
            ),
        )
    })
}

/// Writes `bytes` to `path` atomically and durably: readers see the old file or the complete new
/// one, never a part, even when the writing process is killed, and the data is on disk before the
/// rename (the file is synced), so a power loss cannot leave an empty file under the final name.
///
/// The parent folder is created when missing. On error the temporary file is removed. This is the
/// project's one atomic write; every artefact of every command goes through it.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// Like [`write_atomic`], with the content produced by `fill` into a buffered writer.
pub fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    let tmp = temporary_path(path);
    let written = (|| {
        let file = std::fs::File::create(&tmp)?;
        let mut w = std::io::BufWriter::new(file);
        fill(&mut w)?;
        let file = w
            .into_inner()
            .map_err(std::io::IntoInnerError::into_error)?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    written.map_err(|e| {
        // The temporary file may not exist when creation failed; that is not a second error.
        let _ = std::fs::remove_file(&tmp);
        Error::io(path, e)
    })
}

/// Removes `path` if it exists; a file that is not there is not an error.
pub fn remove_if_present(path: &Path) -> Result<()> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(Error::io(path, e)),
        _ => Ok(()),
    }
}

/// The temporary sibling of `path` while it is being written: `.name.<pid>.tmp`, hidden, and
/// recognisable by [`is_interrupted_write`] after a kill.
pub fn temporary_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

/// Whether a file name is that of a write a killed process left behind (see [`temporary_path`]).
pub fn is_interrupted_write(name: &str) -> bool {
    name.starts_with('.') && name.ends_with(".tmp")
}

/// Encodes pixels as PNG and writes them atomically.
fn write_png(
    path: &Path,
    pixels: &[u8],
    width: u32,
    height: u32,
    color: image::ExtendedColorType,
) -> Result<()> {
    use image::ImageEncoder;
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    let mut bytes = Vec::new();
    PngEncoder::new_with_quality(&mut bytes, CompressionType::Fast, FilterType::Adaptive)
        .write_image(pixels, width, height, color)
        .map_err(|e| Error::ImageEncode {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
    write_atomic(path, &bytes)
}

fn check_len(path: &Path, len: usize, width: u32, height: u32, channels: usize) -> Result<()> {
    let expected = width as usize * height as usize * channels;
    if len == expected {
        Ok(())
    } else {
        Err(Error::ImageEncode {
            path: path.to_path_buf(),
            reason: format!(
                "{len} values given for {width}x{height} with {channels} channels ({expected} needed)"
            ),
        })
    }
}

/// Writes an 8-bit RGB colour image (`-color.png` of the real frames), row-major `r, g, b`.
pub fn write_rgb8_png(path: &Path, rgb: &[u8], width: u32, height: u32) -> Result<()> {
    check_len(path, rgb.len(), width, height, 3)?;
    write_png(path, rgb, width, height, image::ExtendedColorType::Rgb8)
}

/// Writes an 8-bit RGBA colour image (`-color.png` of `data_syn/`, alpha 0 on the background).
pub fn write_rgba8_png(path: &Path, rgba: &[u8], width: u32, height: u32) -> Result<()> {
    check_len(path, rgba.len(), width, height, 4)?;
    write_png(path, rgba, width, height, image::ExtendedColorType::Rgba8)
}

/// Writes a 16-bit greyscale depth image (`-depth.png`: value = depth_m · factor_depth, 0 = no depth).
pub fn write_depth_png(path: &Path, depth: &[u16], width: u32, height: u32) -> Result<()> {
    check_len(path, depth.len(), width, height, 1)?;
    // The encoder takes 16-bit samples in native byte order and stores them big-endian.
    let bytes: Vec<u8> = depth.iter().flat_map(|d| d.to_ne_bytes()).collect();
    write_png(path, &bytes, width, height, image::ExtendedColorType::L16)
}

/// Quantises metres to depth PNG units: `round(depth_m · factor_depth)`, clamped to 0..=65535.
pub fn depth_png_from_m(depth_m: &[f32], factor_depth: f64) -> Vec<u16> {
    depth_m
        .iter()
        .map(|d| {
            (f64::from(*d) * factor_depth)
                .round()
                .clamp(0.0, f64::from(u16::MAX)) as u16
        })
        .collect()
}

/// Writes an 8-bit greyscale label image (`-label.png`: class id per pixel).
pub fn write_label_png(path: &Path, label: &[u8], width: u32, height: u32) -> Result<()> {
    check_len(path, label.len(), width, height, 1)?;
    write_png(path, label, width, height, image::ExtendedColorType::L8)
}

/// Decodes an image file (PNG or JPEG, by content), with errors naming the file.
///
/// The file is read up to [`MAX_IMAGE_FILE_BYTES`], and the header is checked against
/// [`MAX_IMAGE_SIDE_PX`] and [`MAX_IMAGE_DECODED_BYTES`] before any pixel buffer is allocated.
pub fn decode_image(path: &Path) -> Result<image::DynamicImage> {
    use image::ImageDecoder;
    let decode_error = |reason: String| Error::ImageDecode {
        path: path.to_path_buf(),
        reason,
    };
    let bytes = read_limited(path, MAX_IMAGE_FILE_BYTES, "an image")?;
    let format = image::guess_format(&bytes).map_err(|e| decode_error(e.to_string()))?;
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(MAX_IMAGE_DECODED_BYTES);
    let mut reader = image::ImageReader::with_format(std::io::Cursor::new(&bytes), format);
    // The side limits are checked below, after the header is read, to name the size found.
    reader.limits(limits.clone());
    let mut decoder = reader
        .into_decoder()
        .map_err(|e| decode_error(e.to_string()))?;
    let (width, height) = decoder.dimensions();
    let decoded_bytes = decoder.total_bytes();
    if width > MAX_IMAGE_SIDE_PX
        || height > MAX_IMAGE_SIDE_PX
        || decoded_bytes > MAX_IMAGE_DECODED_BYTES
    {
        return Err(decode_error(format!(
            "the header claims {width}x{height} pixels ({decoded_bytes} bytes decoded), beyond the \
             limit of {MAX_IMAGE_SIDE_PX} pixels a side and {} MiB",
            MAX_IMAGE_DECODED_BYTES >> 20
        )));
    }
    limits.max_image_width = Some(MAX_IMAGE_SIDE_PX);
    limits.max_image_height = Some(MAX_IMAGE_SIDE_PX);
    decoder
        .set_limits(limits)
        .map_err(|e| decode_error(e.to_string()))?;
    image::DynamicImage::from_decoder(decoder).map_err(|e| decode_error(e.to_string()))
}

/// Reads a 16-bit depth PNG as raw values, returning `(width, height, values)`.
pub fn read_depth_png(path: &Path) -> Result<(u32, u32, Vec<u16>)> {
    match decode_image(path)? {
        image::DynamicImage::ImageLuma16(img) => Ok((img.width(), img.height(), img.into_raw())),
        other => Err(format_error(path, &other, "16-bit greyscale")),
    }
}

/// Reads an 8-bit label PNG, returning `(width, height, ids)`.
pub fn read_label_png(path: &Path) -> Result<(u32, u32, Vec<u8>)> {
    match decode_image(path)? {
        image::DynamicImage::ImageLuma8(img) => Ok((img.width(), img.height(), img.into_raw())),
        other => Err(format_error(path, &other, "8-bit greyscale")),
    }
}

/// Reads an 8-bit colour PNG: RGB as is, RGBA split into RGB and its alpha plane.
pub fn read_color_png(path: &Path) -> Result<(image::RgbImage, Option<Vec<u8>>)> {
    match decode_image(path)? {
        image::DynamicImage::ImageRgb8(img) => Ok((img, None)),
        image::DynamicImage::ImageRgba8(img) => {
            let (w, h) = img.dimensions();
            let raw = img.into_raw();
            let alpha = raw.iter().skip(3).step_by(4).copied().collect();
            let rgb: Vec<u8> = raw
                .chunks_exact(4)
                .flat_map(|p| [p[0], p[1], p[2]])
                .collect();
            let rgb = image::RgbImage::from_raw(w, h, rgb).ok_or_else(|| Error::ImageDecode {
                path: path.to_path_buf(),
                reason: "RGBA buffer has the wrong length".to_string(),
            })?;
            Ok((rgb, Some(alpha)))
        }
        other => Err(format_error(path, &other, "8-bit RGB or RGBA")),
    }
}

fn format_error(path: &Path, found: &image::DynamicImage, expected: &str) -> Error {
    Error::ImageFormat {
        path: path.to_path_buf(),
        found: format!("{:?}", found.color()),
        expected: expected.to_string(),
    }
}
