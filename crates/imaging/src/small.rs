//! Small pictures of a frame: box-averaged down by an integer scale, grey JPEG.

/// The mean of each `scale` x `scale` block of a `width` x `height` image with rows `stride`
/// bytes apart; edge pixels that do not fill a block are left out.
pub fn downsample(
    pixels: &[u8],
    width: usize,
    height: usize,
    stride: usize,
    scale: usize,
) -> (Vec<u8>, usize, usize) {
    let scale = scale.max(1);
    let (w, h) = (width / scale, height / scale);
    let mut out = vec![0u8; w * h];
    let mut sums = vec![0u32; w];
    let area = (scale * scale) as u32;
    for (y, row_out) in out.chunks_exact_mut(w.max(1)).enumerate().take(h) {
        sums.iter_mut().for_each(|s| *s = 0);
        for dy in 0..scale {
            let start = (y * scale + dy) * stride;
            let Some(row) = pixels.get(start..start + w * scale) else {
                break;
            };
            for (sum, block) in sums.iter_mut().zip(row.chunks_exact(scale)) {
                *sum += block.iter().map(|&p| u32::from(p)).sum::<u32>();
            }
        }
        for (o, s) in row_out.iter_mut().zip(&sums) {
            *o = ((s + area / 2) / area) as u8;
        }
    }
    (out, w, h)
}

#[derive(Debug, thiserror::Error)]
pub enum JpegError {
    #[error("a {0}x{1} image is too large for a JPEG")]
    TooLarge(usize, usize),
    #[error("JPEG encoding")]
    Encode(#[from] jpeg_encoder::EncodingError),
}

/// A grey JPEG of `pixels` (`width` x `height`, tightly packed).
pub fn jpeg(pixels: &[u8], width: usize, height: usize, quality: u8) -> Result<Vec<u8>, JpegError> {
    let too_large = || JpegError::TooLarge(width, height);
    let (w, h) = (
        u16::try_from(width).map_err(|_| too_large())?,
        u16::try_from(height).map_err(|_| too_large())?,
    );
    let mut out = Vec::with_capacity(width * height / 4);
    jpeg_encoder::Encoder::new(&mut out, quality).encode(
        pixels,
        w,
        h,
        jpeg_encoder::ColorType::Luma,
    )?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn downsampling_averages_whole_blocks() {
        // 5x4 image, stride 6: blocks of 2 leave out the last column and the padding.
        let mut pixels = vec![255u8; 6 * 4];
        for y in 0..4 {
            for x in 0..4 {
                pixels[y * 6 + x] = (10 * (y * 4 + x)) as u8;
            }
        }
        let (out, w, h) = downsample(&pixels, 5, 4, 6, 2);
        assert_eq!((w, h), (2, 2));
        // Block (0,0): 0, 10, 40, 50 -> 25.
        assert_eq!(out, vec![25, 45, 105, 125]);
    }

    #[test]
    fn a_grey_jpeg_starts_with_its_marker() -> Result<(), JpegError> {
        let data = jpeg(&[128; 64 * 48], 64, 48, 80)?;
        assert_eq!(&data[..2], &[0xFF, 0xD8], "JPEG start of image");
        assert!(matches!(
            jpeg(&[], 70_000, 1, 80),
            Err(JpegError::TooLarge(..))
        ));
        Ok(())
    }
}
