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
    #[inline(always)]
    pub fn bilinear(&self, x: f32, y: f32) -> f32 {
        // Through i32: one instruction, where f32 to usize needs a range fix-up. `contains`
        // keeps both non-negative.
        let (xi, yi) = (x as i32 as usize, y as i32 as usize);
        let (fx, fy) = (x - xi as f32, y - yi as f32);
        let i = yi * self.width + xi;
        // One bounds check for the four neighbours.
        let p = &self.pixels[i..i + self.width + 2];
        let top = f32::from(p[0]) + (f32::from(p[1]) - f32::from(p[0])) * fx;
        let bottom = f32::from(p[self.width])
            + (f32::from(p[self.width + 1]) - f32::from(p[self.width])) * fx;
        top + (bottom - top) * fy
    }

    /// [`Image::bilinear`] at each `(xs[i], ys[i])` into `out[i]`, eight at a time where the
    /// CPU has AVX2 (the same operations in the same order: the results are identical). Every
    /// point must be [`Image::contains`]ed: one that is not has no meaningful value, and
    /// panics where its pixels lie outside the buffer, as with `bilinear`.
    pub fn bilinear_many(&self, xs: &[f32], ys: &[f32], out: &mut [f32]) {
        assert!(xs.len() == ys.len() && ys.len() == out.len());
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && self.pixels.len() < i32::MAX as usize {
            // SAFETY: the CPU has AVX2, checked just above.
            unsafe { avx2::bilinear_many(self, xs, ys, out) };
            return;
        }
        for ((o, &x), &y) in out.iter_mut().zip(xs).zip(ys) {
            *o = self.bilinear(x, y);
        }
    }
}

/// The sampling loops the detector spends most of its time in, with gathers: the compiler
/// cannot vectorise them on its own (every sample reads pixels of its own).
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::Image;

    /// # Safety
    /// The CPU must have AVX2; `image.pixels.len()` must fit in an `i32`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn bilinear_many(image: &Image, xs: &[f32], ys: &[f32], out: &mut [f32]) {
        let n = out.len();
        let whole = n - n % 8;
        let width = image.width as i32;
        // Each lane reads 4 bytes at its top-left pixel and 4 at the one below: the second
        // read must end inside the buffer (the last row's last pixels go the scalar way).
        let last_start = _mm256_set1_epi32(image.pixels.len() as i32 - 4 - width);
        let (x_end, y_end) = (
            _mm256_set1_ps((image.width - 1) as f32),
            _mm256_set1_ps((image.height - 1) as f32),
        );
        let zero = _mm256_setzero_ps();
        let byte = _mm256_set1_epi32(0xff);
        let row = _mm256_set1_epi32(width);
        let base = image.pixels.as_ptr().cast::<i32>();
        for k in (0..whole).step_by(8) {
            // SAFETY: k + 8 <= n, the length of all three slices.
            let (x, y) = unsafe {
                (
                    _mm256_loadu_ps(xs.as_ptr().add(k)),
                    _mm256_loadu_ps(ys.as_ptr().add(k)),
                )
            };
            // `contains`, lane by lane (false for NaN, as there).
            let inside = _mm256_and_ps(
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_GE_OQ>(x, zero),
                    _mm256_cmp_ps::<_CMP_LT_OQ>(x, x_end),
                ),
                _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_GE_OQ>(y, zero),
                    _mm256_cmp_ps::<_CMP_LT_OQ>(y, y_end),
                ),
            );
            let (xi, yi) = (_mm256_cvttps_epi32(x), _mm256_cvttps_epi32(y));
            let at = _mm256_add_epi32(_mm256_mullo_epi32(yi, row), xi);
            let fits = _mm256_cmpgt_epi32(_mm256_add_epi32(last_start, _mm256_set1_epi32(1)), at);
            let ok = _mm256_and_si256(_mm256_castps_si256(inside), fits);
            if _mm256_movemask_epi8(ok) != -1 {
                for i in k..k + 8 {
                    out[i] = image.bilinear(xs[i], ys[i]);
                }
                continue;
            }
            // SAFETY: every lane is inside the image (so at >= 0) and reads at..at + 4 and
            // at + width..at + width + 4, both inside `pixels` by `fits`.
            let (upper, lower) = unsafe {
                (
                    _mm256_i32gather_epi32::<1>(base, at),
                    _mm256_i32gather_epi32::<1>(base, _mm256_add_epi32(at, row)),
                )
            };
            let pixel = |word: __m256i, shift: i32| {
                let v = if shift == 0 {
                    word
                } else {
                    _mm256_srli_epi32::<8>(word)
                };
                _mm256_cvtepi32_ps(_mm256_and_si256(v, byte))
            };
            let (p00, p01, p10, p11) = (
                pixel(upper, 0),
                pixel(upper, 8),
                pixel(lower, 0),
                pixel(lower, 8),
            );
            let fx = _mm256_sub_ps(x, _mm256_cvtepi32_ps(xi));
            let fy = _mm256_sub_ps(y, _mm256_cvtepi32_ps(yi));
            // As `bilinear`: p0 + (p1 - p0) * f, no fused multiply-add.
            let top = _mm256_add_ps(p00, _mm256_mul_ps(_mm256_sub_ps(p01, p00), fx));
            let bottom = _mm256_add_ps(p10, _mm256_mul_ps(_mm256_sub_ps(p11, p10), fx));
            let value = _mm256_add_ps(top, _mm256_mul_ps(_mm256_sub_ps(bottom, top), fy));
            // SAFETY: k + 8 <= n.
            unsafe { _mm256_storeu_ps(out.as_mut_ptr().add(k), value) };
        }
        for i in whole..n {
            out[i] = image.bilinear(xs[i], ys[i]);
        }
    }
}

/// Asks for `bytes`' cache lines ahead of their use.
pub(crate) fn prefetch(bytes: &[u8]) {
    #[cfg(target_arch = "x86_64")]
    for line in bytes.chunks(64) {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        // SAFETY: a prefetch never faults, and the address is inside `bytes`.
        unsafe { _mm_prefetch::<_MM_HINT_T0>(line.as_ptr().cast()) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = bytes;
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

    #[test]
    fn many_samples_equal_single_ones_to_the_bit() {
        let (w, h) = (37, 29);
        let pixels: Vec<u8> = (0..w * h).map(|i| (i * 7919 % 251) as u8).collect();
        let image = Image::new(&pixels, w, h).unwrap();
        // Points over the whole image, the last row and column's edges included, in numbers
        // that leave a tail after the groups of eight.
        let (mut xs, mut ys) = (Vec::new(), Vec::new());
        for i in 0..203 {
            let t = i as f32 / 202.0;
            xs.push(t * (w as f32 - 1.0001));
            ys.push((1.0 - t * t) * (h as f32 - 1.0001));
        }
        xs.extend([0.0, w as f32 - 1.01, w as f32 - 1.01, 0.0]);
        ys.extend([0.0, h as f32 - 1.01, 0.0, h as f32 - 1.01]);
        let mut many = vec![0.0; xs.len()];
        image.bilinear_many(&xs, &ys, &mut many);
        for ((&x, &y), &v) in xs.iter().zip(&ys).zip(&many) {
            assert_eq!(v.to_bits(), image.bilinear(x, y).to_bits(), "at ({x}, {y})");
        }
    }

    #[test]
    #[should_panic]
    fn a_sample_outside_the_image_panics() {
        let pixels = vec![0u8; 64];
        let image = Image::new(&pixels, 8, 8).unwrap();
        let mut out = [0.0; 8];
        let ys = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 9.0];
        image.bilinear_many(&[1.0; 8], &ys, &mut out);
    }
}
