//! Checkerboard corners: OpenCV's detector and sub-pixel refinement, then one numbering
//! whatever way the detector walked the grid, so both cameras of a view and the board's
//! object points agree.

use opencv::core::{Mat, Point2f, Size, TermCriteria, TermCriteria_Type, Vector};
use opencv::{calib3d, imgproc};
use serde::{Deserialize, Serialize};

use crate::image::Gray;

/// A printed board: inner corners (columns, rows) and the square's side.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardSpec {
    pub inner_corners: [usize; 2],
    pub square_mm: f64,
}

impl BoardSpec {
    pub fn count(&self) -> usize {
        self.inner_corners[0] * self.inner_corners[1]
    }

    /// Corner `k` in the board's own frame (mm, z = 0), row by row.
    pub fn object_point(&self, k: usize) -> [f64; 3] {
        let (i, j) = (k % self.inner_corners[0], k / self.inner_corners[0]);
        [i as f64 * self.square_mm, j as f64 * self.square_mm, 0.0]
    }

    /// Parses `9x6` (inner corners).
    pub fn parse_corners(text: &str) -> Result<[usize; 2], String> {
        let (a, b) = text
            .split_once('x')
            .ok_or_else(|| format!("{text:?}: expected inner corners as COLSxROWS, e.g. 9x6"))?;
        let n = |s: &str| {
            s.trim()
                .parse::<usize>()
                .ok()
                .filter(|&n| n >= 2)
                .ok_or_else(|| format!("{text:?}: {s:?} is not a corner count of 2 or more"))
        };
        let corners = [n(a)?, n(b)?];
        // A board with both counts odd or both even looks the same turned half round: its
        // numbering, and so the two cameras' agreement, would be a guess.
        if corners[0] % 2 == corners[1] % 2 {
            return Err(format!(
                "{text:?}: use a board with one odd and one even count of inner corners \
                 (e.g. 9x6), so its numbering is unambiguous"
            ));
        }
        Ok(corners)
    }
}

/// How the board is seen: directly, or as a virtual image in a mirror (which swaps the
/// grid's handedness in the image).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Seen {
    Direct,
    InMirror,
}

/// The inner corners of `board` in `image` (px), row by row from the corner whose outer
/// diagonal square is dark, or `None` when the board is not found whole.
pub fn find_corners(image: &Gray, board: &BoardSpec, seen: Seen) -> Option<Vec<[f64; 2]>> {
    let corners = detect(image, board).ok().flatten()?;
    canonical(image, board, seen, &corners)
}

fn detect(image: &Gray, board: &BoardSpec) -> opencv::Result<Option<Vec<[f64; 2]>>> {
    let mat = Mat::new_rows_cols_with_data(image.height as i32, image.width as i32, &image.pixels)?;
    let size = Size::new(board.inner_corners[0] as i32, board.inner_corners[1] as i32);
    let mut corners = Vector::<Point2f>::new();
    // The sector-based detector: the classic one spends minutes on an image whose board has
    // more corners than asked for, this one a fraction of a second either way.
    if !calib3d::find_chessboard_corners_sb(
        &mat,
        size,
        &mut corners,
        calib3d::CALIB_CB_NORMALIZE_IMAGE,
    )? {
        return Ok(None);
    }
    // The refinement window: most of a square, clear of the neighbouring corners.
    let square_px = spacing(&corners, board);
    let half = ((square_px * 0.4).round() as i32).clamp(2, 15);
    let criteria = TermCriteria::new(
        TermCriteria_Type::COUNT as i32 + TermCriteria_Type::EPS as i32,
        100,
        1e-4,
    )?;
    // Refined on a smoothed copy: the gradient then spans several pixels on each side of an
    // edge instead of one, and the corner is not quantised to the pixel grid.
    let mut smooth = Mat::default();
    let sigma = (square_px * 0.03).clamp(0.7, 2.5);
    imgproc::gaussian_blur_def(&mat, &mut smooth, Size::new(0, 0), sigma)?;
    imgproc::corner_sub_pix(
        &smooth,
        &mut corners,
        Size::new(half, half),
        Size::new(-1, -1),
        criteria,
    )?;
    Ok(Some(
        corners
            .iter()
            .map(|p| [f64::from(p.x), f64::from(p.y)])
            .collect(),
    ))
}

/// The median distance between neighbouring corners along a row (px).
fn spacing(corners: &Vector<Point2f>, board: &BoardSpec) -> f64 {
    let cols = board.inner_corners[0];
    let mut d: Vec<f64> = (0..corners.len())
        .filter(|k| k % cols + 1 < cols)
        .filter_map(|k| Some((corners.get(k).ok()?, corners.get(k + 1).ok()?)))
        .map(|(a, b)| f64::from((a.x - b.x).hypot(a.y - b.y)))
        .collect();
    d.sort_by(f64::total_cmp);
    d.get(d.len() / 2).copied().unwrap_or(10.0)
}

/// Renumbers a detection so that corner 0 has a dark square on its outer diagonal and the
/// grid has the handedness of a board seen `seen`: the board's own numbering, whichever of
/// the four corners the detector started from.
fn canonical(
    image: &Gray,
    board: &BoardSpec,
    seen: Seen,
    corners: &[[f64; 2]],
) -> Option<Vec<[f64; 2]>> {
    let [cols, rows] = board.inner_corners;
    let at = |c: &[[f64; 2]], i: usize, j: usize| c[j * cols + i];
    let orders: [(bool, bool); 4] = [(false, false), (true, false), (false, true), (true, true)];
    for (flip_i, flip_j) in orders {
        let c: Vec<[f64; 2]> = (0..rows)
            .flat_map(|j| (0..cols).map(move |i| (i, j)))
            .map(|(i, j)| {
                let (si, sj) = (
                    if flip_i { cols - 1 - i } else { i },
                    if flip_j { rows - 1 - j } else { j },
                );
                corners[sj * cols + si]
            })
            .collect();
        let (p0, pi, pj) = (at(&c, 0, 0), at(&c, 1, 0), at(&c, 0, 1));
        let di = [pi[0] - p0[0], pi[1] - p0[1]];
        let dj = [pj[0] - p0[0], pj[1] - p0[1]];
        // Image y runs down: a board seen directly, with its rows along +i and columns
        // along +j, turns clockwise from di to dj... unless a mirror reverses it.
        let cross = di[0] * dj[1] - di[1] * dj[0];
        let handed = match seen {
            Seen::Direct => cross < 0.0,
            Seen::InMirror => cross > 0.0,
        };
        if !handed {
            continue;
        }
        let sample = |a: f64, b: f64| {
            image.mean(
                p0[0] + a * di[0] + b * dj[0],
                p0[1] + a * di[1] + b * dj[1],
                1,
            )
        };
        let (Some(diagonal), Some(beside)) = (sample(-0.5, -0.5), sample(0.5, -0.5)) else {
            continue;
        };
        if diagonal < beside {
            return Some(c);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn board_sizes_parse_and_ambiguous_ones_are_refused() {
        assert_eq!(BoardSpec::parse_corners("9x6"), Ok([9, 6]));
        assert_eq!(BoardSpec::parse_corners(" 4 x 3 "), Ok([4, 3]));
        for bad in ["9", "9x", "ax6", "1x6", "8x6", "9x7"] {
            assert!(BoardSpec::parse_corners(bad).is_err(), "{bad}");
        }
        let b = BoardSpec {
            inner_corners: [9, 6],
            square_mm: 3.5,
        };
        assert_eq!(b.object_point(10), [3.5, 3.5, 0.0]);
    }
}
