//! Observation images for the VLM: crops pasted back at their pixel boxes (a frame
//! reconstructed from what perception kept of it), scaled down, PNG-encoded and sent as
//! base64 `data:image/png` URLs. Crops whose size does not match their box are skipped,
//! never trusted.

use base64::Engine as _;
use cgfm_core::detection::ImageCrop;

/// An RGB u8 image, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// Grey of the pixels no crop covers.
pub const UNKNOWN_GREY: u8 = 96;

/// Margin kept around the union of the boxes when the frame size is unknown.
const REGION_MARGIN_PX: u32 = 8;

fn valid(crop: &ImageCrop, bbox: [u32; 4]) -> bool {
    let [x0, y0, x1, y1] = bbox;
    x1 > x0
        && y1 > y0
        && crop.width == x1 - x0
        && crop.height == y1 - y0
        && crop.rgb.len() as u64 == u64::from(crop.width) * u64::from(crop.height) * 3
}

/// Pastes `pieces` (pixel box in the frame, crop) onto a canvas. With a frame size the
/// canvas is the whole frame; without (0 × 0), the union of the boxes plus a margin.
/// `None` if no piece is usable.
pub fn compose(
    frame_width_px: u32,
    frame_height_px: u32,
    pieces: &[([u32; 4], &ImageCrop)],
) -> Option<RgbImage> {
    let usable: Vec<&([u32; 4], &ImageCrop)> =
        pieces.iter().filter(|(b, c)| valid(c, *b)).collect();
    if usable.is_empty() {
        return None;
    }
    let (ox, oy, width, height) = if frame_width_px > 0 && frame_height_px > 0 {
        (0, 0, frame_width_px, frame_height_px)
    } else {
        let x0 = usable
            .iter()
            .map(|(b, _)| b[0])
            .min()?
            .saturating_sub(REGION_MARGIN_PX);
        let y0 = usable
            .iter()
            .map(|(b, _)| b[1])
            .min()?
            .saturating_sub(REGION_MARGIN_PX);
        let x1 = usable
            .iter()
            .map(|(b, _)| b[2])
            .max()?
            .saturating_add(REGION_MARGIN_PX);
        let y1 = usable
            .iter()
            .map(|(b, _)| b[3])
            .max()?
            .saturating_add(REGION_MARGIN_PX);
        (x0, y0, x1 - x0, y1 - y0)
    };
    // Refuse absurd canvases (corrupt boxes) rather than allocating gigabytes.
    if u64::from(width) * u64::from(height) > 16_000_000 {
        return None;
    }
    let mut canvas = RgbImage {
        width,
        height,
        rgb: vec![UNKNOWN_GREY; width as usize * height as usize * 3],
    };
    for ([x0, y0, _, _], crop) in usable {
        for row in 0..crop.height {
            let Some(cy) = (y0 + row).checked_sub(oy).filter(|&y| y < height) else {
                continue;
            };
            for col in 0..crop.width {
                let Some(cx) = (x0 + col).checked_sub(ox).filter(|&x| x < width) else {
                    continue;
                };
                let src = (row as usize * crop.width as usize + col as usize) * 3;
                let dst = (cy as usize * width as usize + cx as usize) * 3;
                canvas.rgb[dst..dst + 3].copy_from_slice(&crop.rgb[src..src + 3]);
            }
        }
    }
    Some(canvas)
}

/// Box-filter downscale so that the longer side is at most `max_side_px` (never up).
pub fn downscale(image: &RgbImage, max_side_px: u32) -> RgbImage {
    let longer = image.width.max(image.height);
    if longer <= max_side_px || max_side_px == 0 {
        return image.clone();
    }
    let scale = f64::from(max_side_px) / f64::from(longer);
    let w = ((f64::from(image.width) * scale).round() as u32).max(1);
    let h = ((f64::from(image.height) * scale).round() as u32).max(1);
    let mut rgb = vec![0u8; w as usize * h as usize * 3];
    for y in 0..h {
        let sy0 = (u64::from(y) * u64::from(image.height) / u64::from(h)) as u32;
        let sy1 = ((u64::from(y + 1) * u64::from(image.height)).div_ceil(u64::from(h)) as u32)
            .max(sy0 + 1);
        for x in 0..w {
            let sx0 = (u64::from(x) * u64::from(image.width) / u64::from(w)) as u32;
            let sx1 = ((u64::from(x + 1) * u64::from(image.width)).div_ceil(u64::from(w)) as u32)
                .max(sx0 + 1);
            let mut sum = [0u64; 3];
            let mut n = 0u64;
            for sy in sy0..sy1.min(image.height) {
                for sx in sx0..sx1.min(image.width) {
                    let i = (sy as usize * image.width as usize + sx as usize) * 3;
                    for (k, s) in sum.iter_mut().enumerate() {
                        *s += u64::from(image.rgb[i + k]);
                    }
                    n += 1;
                }
            }
            let o = (y as usize * w as usize + x as usize) * 3;
            for k in 0..3 {
                rgb[o + k] = (sum[k] / n.max(1)) as u8;
            }
        }
    }
    RgbImage {
        width: w,
        height: h,
        rgb,
    }
}

/// PNG bytes of an image.
pub fn encode_png(image: &RgbImage) -> Result<Vec<u8>, cgfm_picture::PngError> {
    cgfm_picture::encode_rgb_png(image.width, image.height, &image.rgb)
}

/// `data:image/png;base64,…` of an image, scaled to `max_side_px`.
pub fn png_data_url(image: &RgbImage, max_side_px: u32) -> Result<String, cgfm_picture::PngError> {
    let png = encode_png(&downscale(image, max_side_px))?;
    Ok(format!(
        "data:image/png;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(png)
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn crop(w: u32, h: u32, value: u8) -> ImageCrop {
        ImageCrop {
            width: w,
            height: h,
            rgb: vec![value; (w * h * 3) as usize],
        }
    }

    #[test]
    fn crops_land_at_their_boxes_and_bad_ones_are_skipped() {
        let a = crop(2, 2, 200);
        let bad = crop(3, 3, 10); // box says 2 × 2
        let img = compose(6, 4, &[([1, 1, 3, 3], &a), ([3, 0, 5, 2], &bad)]).unwrap();
        assert_eq!((img.width, img.height), (6, 4));
        let px = |x: usize, y: usize| img.rgb[(y * 6 + x) * 3];
        assert_eq!(px(1, 1), 200);
        assert_eq!(px(2, 2), 200);
        assert_eq!(px(0, 0), UNKNOWN_GREY);
        assert_eq!(px(4, 1), UNKNOWN_GREY);
        assert!(compose(6, 4, &[([3, 0, 5, 2], &bad)]).is_none());
        // Without a frame size: the union of the boxes plus the margin.
        let img = compose(0, 0, &[([20, 30, 22, 32], &a)]).unwrap();
        assert_eq!(
            (img.width, img.height),
            (2 + 2 * REGION_MARGIN_PX, 2 + 2 * REGION_MARGIN_PX)
        );
    }

    #[test]
    fn downscale_averages_and_png_round_trips() {
        let mut big = RgbImage {
            width: 4,
            height: 2,
            rgb: vec![0; 24],
        };
        big.rgb[..6].copy_from_slice(&[100, 100, 100, 200, 200, 200]);
        let small = downscale(&big, 2);
        assert_eq!((small.width, small.height), (2, 1));
        assert_eq!(small.rgb[0], 75); // mean of 100, 200, 0, 0
        let url = png_data_url(&big, 448).unwrap();
        let b64 = url.strip_prefix("data:image/png;base64,").unwrap();
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(b64)
            .unwrap();
        let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        let reader = decoder.read_info().unwrap();
        assert_eq!((reader.info().width, reader.info().height), (4, 2));
    }
}
