//! PNG encoding of 8-bit RGB pixels, in memory or to a file.

use std::path::Path;

use crate::canvas::Canvas;

/// Why a picture could not be encoded or written.
#[derive(Debug, thiserror::Error)]
pub enum PngError {
    #[error("{width}x{height} RGB needs {expected} bytes, got {got}")]
    Size {
        width: u32,
        height: u32,
        expected: usize,
        got: usize,
    },
    #[error("encoding PNG: {0}")]
    Encode(#[from] png::EncodingError),
    #[error("writing {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}

fn check_size(width: u32, height: u32, rgb: &[u8]) -> Result<(), PngError> {
    let expected = 3 * width as usize * height as usize;
    if rgb.len() == expected {
        Ok(())
    } else {
        Err(PngError::Size {
            width,
            height,
            expected,
            got: rgb.len(),
        })
    }
}

fn encode_to<W: std::io::Write>(
    out: W,
    width: u32,
    height: u32,
    rgb: &[u8],
) -> Result<(), PngError> {
    check_size(width, height, rgb)?;
    let mut encoder = png::Encoder::new(out, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(rgb)?;
    writer.finish()?;
    Ok(())
}

/// Row-major 8-bit RGB (`3 · width · height` bytes) as PNG bytes.
pub fn encode_rgb_png(width: u32, height: u32, rgb: &[u8]) -> Result<Vec<u8>, PngError> {
    let mut out = Vec::new();
    encode_to(&mut out, width, height, rgb)?;
    Ok(out)
}

/// Writes row-major 8-bit RGB as a PNG file, creating its folder.
pub fn write_rgb_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<(), PngError> {
    let io = |source: std::io::Error| PngError::Io {
        path: path.display().to_string(),
        source,
    };
    check_size(width, height, rgb)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let file = std::fs::File::create(path).map_err(io)?;
    encode_to(std::io::BufWriter::new(file), width, height, rgb)
}

/// Writes the canvas as a PNG file, creating its folder.
pub fn write_png(path: &Path, canvas: &Canvas) -> Result<(), PngError> {
    write_rgb_png(path, canvas.width, canvas.height, &canvas.rgb)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encoded_pixels_decode_unchanged() {
        let mut canvas = Canvas::new(5, 3, [10, 20, 30]);
        canvas.put(4, 2, [255, 0, 128]);
        let bytes = encode_rgb_png(canvas.width, canvas.height, &canvas.rgb).expect("encode");
        let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut reader = decoder.read_info().expect("header");
        let mut pixels = vec![0; reader.output_buffer_size().expect("size")];
        let info = reader.next_frame(&mut pixels).expect("frame");
        assert_eq!((info.width, info.height), (5, 3));
        assert_eq!(info.color_type, png::ColorType::Rgb);
        assert_eq!(&pixels[..info.buffer_size()], canvas.rgb.as_slice());
    }

    #[test]
    fn a_short_buffer_is_an_error_not_a_panic() {
        assert!(matches!(
            encode_rgb_png(2, 2, &[0; 11]),
            Err(PngError::Size { expected: 12, .. })
        ));
    }
}
