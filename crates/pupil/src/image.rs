//! A borrowed Mono8 image and the few sampling operations the detector needs.

/// A Mono8 image: `width * height` bytes, row-major, no padding.
#[derive(Clone, Copy)]
pub struct Image<'a> {
    pub pixels: &'a [u8],
    pub width: usize,
    pub height: usize,
}

impl<'a> Image<'a> {
    /// `None` when the buffer does not hold exactly `width * height` bytes.
    pub fn new(pixels: &'a [u8], width: usize, height: usize) -> Option<Image<'a>> {
        (width >= 8 && height >= 8 && pixels.len() == width * height).then_some(Image {
            pixels,
            width,
            height,
        })
    }

    pub fn row(&self, y: usize) -> &'a [u8] {
        &self.pixels[y * self.width..(y + 1) * self.width]
    }

    pub fn at(&self, x: usize, y: usize) -> u8 {
        self.pixels[y * self.width + x]
    }

    /// Whether a bilinear sample at (x, y) has all four neighbours inside the image.
    pub fn contains(&self, x: f32, y: f32) -> bool {
        x >= 0.0 && y >= 0.0 && x < (self.width - 1) as f32 && y < (self.height - 1) as f32
    }

    /// Bilinear interpolation at (x, y), pixel centres at integers; the caller checks
    /// [`Image::contains`].
    pub fn bilinear(&self, x: f32, y: f32) -> f32 {
        let (xi, yi) = (x as usize, y as usize);
        let (fx, fy) = (x - xi as f32, y - yi as f32);
        let i = yi * self.width + xi;
        // One bounds check for the four neighbours.
        let p = &self.pixels[i..i + self.width + 2];
        let top = f32::from(p[0]) + (f32::from(p[1]) - f32::from(p[0])) * fx;
        let bottom = f32::from(p[self.width])
            + (f32::from(p[self.width + 1]) - f32::from(p[self.width])) * fx;
        top + (bottom - top) * fy
    }
}

/// An axis-aligned pixel rectangle, `x0..x1` by `y0..y1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    pub x0: usize,
    pub y0: usize,
    pub x1: usize,
    pub y1: usize,
}

impl Window {
    pub fn full(image: &Image) -> Window {
        Window {
            x0: 0,
            y0: 0,
            x1: image.width,
            y1: image.height,
        }
    }

    /// The square of half-size `reach` around `centre`, clipped to the image.
    pub fn around(image: &Image, centre: [f64; 2], reach: f64) -> Window {
        let clip = |v: f64, hi: usize| (v.max(0.0) as usize).min(hi);
        Window {
            x0: clip(centre[0] - reach, image.width),
            y0: clip(centre[1] - reach, image.height),
            x1: clip(centre[0] + reach + 1.0, image.width),
            y1: clip(centre[1] + reach + 1.0, image.height),
        }
    }

    pub fn width(&self) -> usize {
        self.x1.saturating_sub(self.x0)
    }

    pub fn height(&self) -> usize {
        self.y1.saturating_sub(self.y0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_interpolates_between_pixel_centres() {
        let mut pixels = vec![0u8; 64];
        pixels[8 * 3 + 4] = 100;
        let image = Image::new(&pixels, 8, 8).unwrap();
        assert_eq!(image.bilinear(4.0, 3.0), 100.0);
        assert_eq!(image.bilinear(4.5, 3.0), 50.0);
        assert_eq!(image.bilinear(3.5, 2.5), 25.0);
        assert!(Image::new(&pixels, 8, 7).is_none());
    }
}
