//! The eye crop's window: a fixed size or one sized from the pupil, centred on the pupil,
//! moved only when the pupil drifts past a quarter of the window, so consecutive crops
//! share their place.

/// Size in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CropSize {
    pub width_px: u32,
    pub height_px: u32,
}

/// What `--crop-px` asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CropSpec {
    Fixed(CropSize),
    /// Square, holding the window the detector searches while it tracks (2.2 semi-major
    /// axes and 16 px around the last centre, crates/pupil) and so the iris rings of its
    /// torsion (within 1.9 semi-major axes).
    Pupil,
}

impl std::fmt::Display for CropSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CropSpec::Fixed(size) => write!(f, "{}x{}", size.width_px, size.height_px),
            CropSpec::Pupil => f.write_str("pupil"),
        }
    }
}

impl std::str::FromStr for CropSpec {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        if text == "pupil" {
            return Ok(CropSpec::Pupil);
        }
        text.parse().map(CropSpec::Fixed)
    }
}

/// The pupil-sized window's side: grown at once, shrunk only past this much slack, so a
/// pupil's small changes do not move the window every frame.
const PUPIL_STEP_PX: u32 = 32;
/// The pupil-sized window before the first pupil and at least.
const PUPIL_MIN_PX: u32 = 128;

/// The side of the square that holds the detector's tracking window around a pupil of
/// `semi_major_px`, rounded up to [`PUPIL_STEP_PX`].
pub fn pupil_side(semi_major_px: f64) -> u32 {
    let reach = 2.2 * semi_major_px.max(0.0) + 16.0;
    let side = (2.0 * reach).ceil().min(f64::from(u32::MAX / 2)) as u32;
    side.div_ceil(PUPIL_STEP_PX).max(1) * PUPIL_STEP_PX
}

impl std::str::FromStr for CropSize {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let (w, h) = text
            .split_once('x')
            .ok_or_else(|| format!("{text:?} is not WIDTHxHEIGHT (e.g. 512x448) or pupil"))?;
        let parse = |s: &str| {
            s.parse::<u32>()
                .ok()
                .filter(|v| *v >= 16)
                .ok_or_else(|| format!("{text:?}: sizes are whole pixels, at least 16"))
        };
        Ok(CropSize {
            width_px: parse(w)?,
            height_px: parse(h)?,
        })
    }
}

/// Where one camera's crop lies in its frames.
#[derive(Debug)]
pub struct CropWindow {
    size: CropSize,
    /// Sized from the pupil (`--crop-px pupil`).
    from_pupil: bool,
    frame: [u32; 2],
    origin: Option<[u32; 2]>,
    /// Another window the crop must hold (the watchdog's), clamped to the frame.
    kept: Option<[u32; 4]>,
}

impl CropWindow {
    pub fn new(spec: CropSpec, frame_width: u32, frame_height: u32) -> CropWindow {
        let (size, from_pupil) = match spec {
            CropSpec::Fixed(size) => (size, false),
            CropSpec::Pupil => (
                CropSize {
                    width_px: PUPIL_MIN_PX,
                    height_px: PUPIL_MIN_PX,
                },
                true,
            ),
        };
        CropWindow {
            size: CropSize {
                width_px: size.width_px.min(frame_width),
                height_px: size.height_px.min(frame_height),
            },
            from_pupil,
            frame: [frame_width, frame_height],
            origin: None,
            kept: None,
        }
    }

    /// Follows the pupil (its centre in frame pixels, its semi-major axis); `None` keeps
    /// the window where it is (the centre of the frame before any pupil was seen).
    pub fn follow(&mut self, pupil: Option<([f64; 2], f64)>) {
        if let (true, Some((_, semi_major))) = (self.from_pupil, pupil) {
            let side = pupil_side(semi_major).max(PUPIL_MIN_PX);
            let current = self.size.width_px.max(self.size.height_px);
            if side > current || side + PUPIL_STEP_PX < current {
                self.size = CropSize {
                    width_px: side.min(self.frame[0]),
                    height_px: side.min(self.frame[1]),
                };
                // Placed afresh around the pupil.
                self.origin = None;
            }
        }
        let pupil = pupil.map(|(centre, _)| centre);
        let [w, h] = [self.size.width_px, self.size.height_px];
        let place = |centre: [f64; 2]| -> [u32; 2] {
            let x = (centre[0] - f64::from(w) / 2.0)
                .round()
                .clamp(0.0, f64::from(self.frame[0] - w));
            let y = (centre[1] - f64::from(h) / 2.0)
                .round()
                .clamp(0.0, f64::from(self.frame[1] - h));
            [x as u32, y as u32]
        };
        match (pupil, self.origin) {
            (Some(p), Some(o)) => {
                let dx = p[0] - (f64::from(o[0]) + f64::from(w) / 2.0);
                let dy = p[1] - (f64::from(o[1]) + f64::from(h) / 2.0);
                if dx.abs() > f64::from(w) / 4.0 || dy.abs() > f64::from(h) / 4.0 {
                    self.origin = Some(place(p));
                }
            }
            (Some(p), None) => self.origin = Some(place(p)),
            (None, None) => {
                self.origin = Some(place([
                    f64::from(self.frame[0]) / 2.0,
                    f64::from(self.frame[1]) / 2.0,
                ]))
            }
            (None, Some(_)) => {}
        }
    }

    /// Makes the crop also hold `window` (x, y, width, height) from now on; `None` or an
    /// empty window: only the pupil's.
    pub fn keep(&mut self, window: Option<[u32; 4]>) {
        self.kept = window.and_then(|[x, y, w, h]| {
            let x1 = x.saturating_add(w).min(self.frame[0]);
            let y1 = y.saturating_add(h).min(self.frame[1]);
            (x < x1 && y < y1).then(|| [x, y, x1 - x, y1 - y])
        });
    }

    /// x, y, width, height: the pupil's window, grown to hold the kept one.
    pub fn window(&self) -> [u32; 4] {
        let [x, y] = self.origin.unwrap_or([0, 0]);
        let own = [x, y, self.size.width_px, self.size.height_px];
        match self.kept {
            None => own,
            Some([kx, ky, kw, kh]) => {
                let (x0, y0) = (own[0].min(kx), own[1].min(ky));
                let x1 = (own[0] + own[2]).max(kx + kw);
                let y1 = (own[1] + own[3]).max(ky + kh);
                [x0, y0, x1 - x0, y1 - y0]
            }
        }
    }

    /// Copies the window out of a frame of `stride` bytes per row.
    pub fn copy(&self, pixels: &[u8], stride: usize, out: &mut Vec<u8>) {
        let [x, y, w, h] = self.window().map(|v| v as usize);
        out.clear();
        out.reserve(w * h);
        for row in y..y + h {
            let start = row * stride + x;
            if let Some(line) = pixels.get(start..start + w) {
                out.extend_from_slice(line);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_window_follows_the_pupil_lazily_and_stays_inside() {
        let size: CropSpec = "100x80".parse().unwrap();
        let mut crop = CropWindow::new(size, 640, 480);
        let at = |x: f64, y: f64| Some(([x, y], 20.0));
        crop.follow(None);
        assert_eq!(crop.window(), [270, 200, 100, 80]);
        crop.follow(at(330.0, 250.0));
        assert_eq!(
            crop.window(),
            [270, 200, 100, 80],
            "within a quarter: stays"
        );
        crop.follow(at(400.0, 250.0));
        assert_eq!(crop.window(), [350, 210, 100, 80]);
        crop.follow(at(5.0, 470.0));
        assert_eq!(crop.window(), [0, 400, 100, 80], "clamped to the frame");
        let pixels: Vec<u8> = (0..640 * 480).map(|i| (i % 251) as u8).collect();
        let mut out = Vec::new();
        crop.copy(&pixels, 640, &mut out);
        assert_eq!(out.len(), 100 * 80);
        assert_eq!(out[0], pixels[400 * 640]);
        assert_eq!(out[100 * 79 + 99], pixels[479 * 640 + 99]);
        assert!("12x20".parse::<CropSize>().is_err());
        assert!("pupils".parse::<CropSpec>().is_err());
    }

    #[test]
    fn a_pupil_sized_window_holds_the_detectors_tracking_window() {
        // The detector searches 2.2 semi-major axes and 16 px around the last centre.
        for semi_major in [0.0, 10.0, 55.0, 58.3, 90.0] {
            let side = pupil_side(semi_major);
            assert!(
                f64::from(side) >= 2.0 * (2.2 * semi_major + 16.0),
                "{semi_major}"
            );
            assert!(f64::from(side) < 2.0 * (2.2 * semi_major + 16.0) + 32.0);
            assert_eq!(side % 32, 0);
        }
        let mut crop = CropWindow::new(CropSpec::Pupil, 1280, 1024);
        crop.follow(None);
        assert_eq!(crop.window(), [576, 448, 128, 128], "before any pupil");
        crop.follow(Some(([600.0, 500.0], 55.0)));
        assert_eq!(crop.window(), [600 - 144, 500 - 144, 288, 288]);
        // A little smaller or larger within the step: the window stays.
        crop.follow(Some(([601.0, 500.0], 52.0)));
        assert_eq!(crop.window(), [600 - 144, 500 - 144, 288, 288]);
        // Dilated past it: grown at once, around the pupil.
        crop.follow(Some(([610.0, 500.0], 70.0)));
        assert_eq!(pupil_side(70.0), 352);
        assert_eq!(crop.window(), [610 - 176, 500 - 176, 352, 352]);
        // Constricted by more than a step: shrunk.
        crop.follow(Some(([610.0, 500.0], 40.0)));
        assert_eq!(pupil_side(40.0), 224);
        assert_eq!(crop.window(), [610 - 112, 500 - 112, 224, 224]);
        // A huge pupil is clamped to the frame.
        crop.follow(Some(([640.0, 512.0], 500.0)));
        assert_eq!(crop.window(), [0, 0, 1280, 1024]);
        assert_eq!("pupil".parse::<CropSpec>(), Ok(CropSpec::Pupil));
        assert_eq!(CropSpec::Pupil.to_string(), "pupil");
    }

    #[test]
    fn the_window_holds_the_watchdogs_window_too() {
        let size: CropSpec = "100x80".parse().unwrap();
        let mut crop = CropWindow::new(size, 640, 480);
        crop.follow(Some(([320.0, 240.0], 20.0)));
        assert_eq!(crop.window(), [270, 200, 100, 80]);
        // Overlapping to the lower right: the crop grows to the union.
        crop.keep(Some([300, 230, 100, 80]));
        assert_eq!(crop.window(), [270, 200, 130, 110]);
        // Apart, and reaching past the frame: clamped.
        crop.keep(Some([600, 0, 100, 80]));
        assert_eq!(crop.window(), [270, 0, 370, 280]);
        // Empty or unknown: the pupil's window alone.
        crop.keep(Some([0; 4]));
        assert_eq!(crop.window(), [270, 200, 100, 80]);
        crop.keep(None);
        assert_eq!(crop.window(), [270, 200, 100, 80]);
        let pixels: Vec<u8> = (0..640 * 480).map(|i| (i % 251) as u8).collect();
        let mut out = Vec::new();
        crop.keep(Some([300, 230, 100, 80]));
        crop.copy(&pixels, 640, &mut out);
        assert_eq!(out.len(), 130 * 110);
        assert_eq!(out[130 * 109 + 129], pixels[309 * 640 + 399]);
        assert!("512".parse::<CropSize>().is_err());
    }
}
