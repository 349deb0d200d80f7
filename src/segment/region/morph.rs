//! Mask operations: the majority fill of pixels without depth, and the closing and hole
//! filling of a grown region (by `imageproc`).

use image::{GrayImage, Luma};
use imageproc::distance_transform::Norm;
use imageproc::morphology::{dilate_mut, erode_mut};
use imageproc::region_labelling::{connected_components, Connectivity};

// Hand-written: a vote among the pixels that have depth only, which no imageproc filter takes.
/// Gives every pixel without depth the majority label of the pixels with depth in the square
/// of radius `r` around it (background where there are none), by summed-area tables.
pub(super) fn fill_depth_holes(fg: &mut [bool], valid: &[bool], (w, h): (usize, usize), r: usize) {
    if r == 0 || fg.len() != w * h || valid.len() != w * h {
        return;
    }
    let stride = w + 1;
    let mut valid_sum = vec![0u32; stride * (h + 1)];
    let mut fg_sum = vec![0u32; stride * (h + 1)];
    for y in 0..h {
        let (mut row_valid, mut row_fg) = (0u32, 0u32);
        for x in 0..w {
            let i = y * w + x;
            row_valid += valid[i] as u32;
            row_fg += fg[i] as u32;
            let at = (y + 1) * stride + x + 1;
            valid_sum[at] = valid_sum[at - stride] + row_valid;
            fg_sum[at] = fg_sum[at - stride] + row_fg;
        }
    }
    let boxed = |t: &[u32], x0: usize, y0: usize, x1: usize, y1: usize| {
        t[y1 * stride + x1] + t[y0 * stride + x0] - t[y0 * stride + x1] - t[y1 * stride + x0]
    };
    for y in 0..h {
        let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
        for x in 0..w {
            let i = y * w + x;
            if valid[i] {
                continue;
            }
            let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
            let n = boxed(&valid_sum, x0, y0, x1, y1);
            let f = boxed(&fg_sum, x0, y0, x1, y1);
            fg[i] = n > 0 && 2 * f > n;
        }
    }
}

/// [`close_and_fill`] on the window around the region's bounding box (inclusive bounds) that
/// is wide enough to give the same result as on the whole image: everything outside the box
/// is background, so only a margin for the dilation and one ring of background are needed.
pub(super) fn close_and_fill_within(
    mask: &mut [bool],
    (w, h): (usize, usize),
    (x_min, y_min, x_max, y_max): (i64, i64, i64, i64),
    r: usize,
) {
    if x_max < x_min || y_max < y_min {
        return;
    }
    let margin = 2 * r as i64 + 2;
    let x0 = (x_min - margin).max(0) as usize;
    let y0 = (y_min - margin).max(0) as usize;
    let x1 = ((x_max + margin + 1) as usize).min(w);
    let y1 = ((y_max + margin + 1) as usize).min(h);
    let (ww, wh) = (x1 - x0, y1 - y0);
    let mut window: Vec<bool> = (y0..y1)
        .flat_map(|y| mask[y * w + x0..y * w + x1].iter().copied())
        .collect();
    close_and_fill(&mut window, ww, wh, r);
    for (row, y) in window.chunks_exact(ww).zip(y0..y1) {
        mask[y * w + x0..y * w + x1].copy_from_slice(row);
    }
}

/// Morphological closing with a square of radius `r`, then filling of enclosed holes.
fn close_and_fill(mask: &mut [bool], w: usize, h: usize, r: usize) {
    if r > 0 {
        let mut image = gray(mask, w, h);
        square(&mut image, r, true);
        square(&mut image, r, false);
        for (m, p) in mask.iter_mut().zip(image.iter()) {
            *m = *p > 0;
        }
    }
    fill_holes(mask, w, h);
}

/// A `w`×`h` mask as a 0/255 image.
fn gray(mask: &[bool], w: usize, h: usize) -> GrayImage {
    GrayImage::from_fn(w as u32, h as u32, |x, y| {
        Luma([255 * mask[y as usize * w + x as usize] as u8])
    })
}

/// The longest step [`square`] hands to imageproc: its distances saturate at 255.
const MAX_STEP: usize = 254;

/// Dilation (`grow`) or erosion of a 0/255 image by the square of radius `r`, the window
/// clipped to the image (what lies outside neither adds nor removes). imageproc's L∞ distance
/// is the square's; a larger radius is taken in steps (squares add up), and an image with
/// nothing to grow from or erode from is left as it is (imageproc's distances there are the
/// image's size, not infinite).
fn square(image: &mut GrayImage, r: usize, grow: bool) {
    let mut left = r;
    while left > 0 {
        let source = if grow { 255 } else { 0 };
        if !image.contains(&source) {
            return;
        }
        let k = left.min(MAX_STEP);
        if grow {
            dilate_mut(image, Norm::LInf, k as u8);
        } else {
            erode_mut(image, Norm::LInf, k as u8);
        }
        left -= k;
    }
}

/// Sets the background that cannot be reached from the border (4-connected) to foreground.
fn fill_holes(mask: &mut [bool], w: usize, h: usize) {
    // Within a ring of background, what the border reaches is the ring's region (the first
    // label); the ring also keeps imageproc's labelling off a one-pixel image, where it panics.
    let image = GrayImage::from_fn(w as u32 + 2, h as u32 + 2, |x, y| {
        let (x, y) = (x as usize, y as usize);
        let inside = (1..=w).contains(&x) && (1..=h).contains(&y);
        Luma([(inside && mask[(y - 1) * w + x - 1]) as u8])
    });
    // The mask is the labelling's background: the regions are those of the background.
    let labels = connected_components(&image, Connectivity::Four, Luma([1u8]));
    let ring = labels.get_pixel(0, 0)[0];
    for (i, m) in mask.iter_mut().enumerate() {
        *m = labels.get_pixel((i % w) as u32 + 1, (i / w) as u32 + 1)[0] != ring;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn windowed_closing_equals_closing_the_whole_image() {
        let (w, h) = (50usize, 40usize);
        let mut mask = vec![false; w * h];
        // A ring with a 1-px gap (closed), a hole inside (filled), touching the left border.
        for y in 10..30 {
            for x in 0..25 {
                let edge = y == 10 || y == 29 || x == 24;
                mask[y * w + x] = edge && !(x == 24 && y == 20);
            }
        }
        mask[15 * w] = true;
        let mut whole = mask.clone();
        close_and_fill(&mut whole, w, h, 2);
        let mut windowed = mask.clone();
        close_and_fill_within(&mut windowed, (w, h), (0, 10, 24, 29), 2);
        assert_eq!(whole, windowed);
        assert!(windowed[20 * w + 24], "the gap is closed");
    }

    /// The hand-written closing and hole filling that imageproc replaced: the reference.
    mod reference {
        /// Morphological closing with a square of radius `r`, then filling of enclosed holes.
        pub(super) fn close_and_fill(mask: &mut [bool], w: usize, h: usize, r: usize) {
            if r > 0 {
                let dilated = box_filter(mask, w, h, r, true);
                let closed = box_filter(&dilated, w, h, r, false);
                mask.copy_from_slice(&closed);
            }
            // Background reachable from the border stays background; the rest is a hole.
            let mut outside = vec![false; w * h];
            let mut stack: Vec<usize> = Vec::new();
            for x in 0..w {
                stack.push(x);
                stack.push((h - 1) * w + x);
            }
            for y in 0..h {
                stack.push(y * w);
                stack.push(y * w + w - 1);
            }
            while let Some(i) = stack.pop() {
                if mask[i] || outside[i] {
                    continue;
                }
                outside[i] = true;
                let (x, y) = (i % w, i / w);
                if x > 0 {
                    stack.push(i - 1);
                }
                if x + 1 < w {
                    stack.push(i + 1);
                }
                if y > 0 {
                    stack.push(i - w);
                }
                if y + 1 < h {
                    stack.push(i + w);
                }
            }
            for (m, o) in mask.iter_mut().zip(&outside) {
                *m = !o;
            }
        }

        /// Separable square dilation (`grow`) or erosion of radius `r`.
        pub(super) fn box_filter(
            mask: &[bool],
            w: usize,
            h: usize,
            r: usize,
            grow: bool,
        ) -> Vec<bool> {
            let pass = |src: &[bool], horizontal: bool| -> Vec<bool> {
                let mut out = vec![false; w * h];
                for y in 0..h {
                    for x in 0..w {
                        let (lo, hi, pos) = if horizontal { (0, w, x) } else { (0, h, y) };
                        let a = pos.saturating_sub(r).max(lo);
                        let b = (pos + r + 1).min(hi);
                        let mut any = !grow;
                        for q in a..b {
                            let v = if horizontal {
                                src[y * w + q]
                            } else {
                                src[q * w + x]
                            };
                            if grow && v {
                                any = true;
                                break;
                            }
                            if !grow && !v {
                                any = false;
                                break;
                            }
                        }
                        out[y * w + x] = any;
                    }
                }
                out
            };
            let first = pass(mask, true);
            pass(&first, false)
        }
    }

    /// A random mask: speckle of a random density over a few filled and hollow rectangles.
    fn random_mask(rng: &mut ChaCha8Rng, w: usize, h: usize) -> Vec<bool> {
        let density = rng.random_range(0.0..0.4f32);
        let mut m: Vec<bool> = (0..w * h).map(|_| rng.random::<f32>() < density).collect();
        for _ in 0..rng.random_range(0..6) {
            let (x0, y0) = (rng.random_range(0..w), rng.random_range(0..h));
            let (x1, y1) = (rng.random_range(x0..w), rng.random_range(y0..h));
            let hollow = rng.random_bool(0.5);
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let rim = x == x0 || x == x1 || y == y0 || y == y1;
                    if rim || !hollow {
                        m[y * w + x] = true;
                    }
                }
            }
        }
        m
    }

    /// Sizes and radii: small images and radii, radii beyond the image, and radii past
    /// imageproc's 255 on images longer than that.
    fn cases(rng: &mut ChaCha8Rng) -> Vec<(usize, usize, usize)> {
        let mut out = Vec::new();
        for _ in 0..300 {
            let (w, h) = (rng.random_range(1..48), rng.random_range(1..48));
            out.push((w, h, rng.random_range(0..8)));
        }
        for _ in 0..30 {
            let (w, h) = (rng.random_range(1..6), rng.random_range(1..6));
            out.push((w, h, rng.random_range(0..300)));
        }
        for _ in 0..10 {
            let (w, h) = (rng.random_range(250..320), rng.random_range(1..4));
            out.push((w, h, rng.random_range(250..300)));
        }
        out
    }

    #[test]
    fn imageproc_squares_equal_the_box_filter() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let small = small_masks().flat_map(|(w, h, m)| (0..4).map(move |r| (w, h, r, m.clone())));
        let random: Vec<_> = cases(&mut rng)
            .into_iter()
            .map(|(w, h, r)| (w, h, r, random_mask(&mut rng, w, h)))
            .collect();
        for (w, h, r, mask) in small.chain(random) {
            for grow in [true, false] {
                let mut image = gray(&mask, w, h);
                square(&mut image, r, grow);
                let got: Vec<bool> = image.iter().map(|p| *p > 0).collect();
                let want = reference::box_filter(&mask, w, h, r, grow);
                assert_eq!(got, want, "{w}×{h}, r = {r}, grow = {grow}");
            }
        }
    }

    /// Every mask of up to 3×3 pixels.
    fn small_masks() -> impl Iterator<Item = (usize, usize, Vec<bool>)> {
        (1..=3usize).flat_map(|w| {
            (1..=3usize).flat_map(move |h| {
                (0..1u32 << (w * h))
                    .map(move |bits| (w, h, (0..w * h).map(|i| bits >> i & 1 == 1).collect()))
            })
        })
    }

    #[test]
    fn imageproc_closing_and_hole_filling_equal_the_hand_written_ones() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        for (w, h, mask) in small_masks() {
            for r in 0..4 {
                let mut got = mask.clone();
                close_and_fill(&mut got, w, h, r);
                let mut want = mask.clone();
                reference::close_and_fill(&mut want, w, h, r);
                assert_eq!(got, want, "{w}×{h}, r = {r}, {mask:?}");
            }
        }
        for (w, h, r) in cases(&mut rng) {
            let mask = random_mask(&mut rng, w, h);
            let mut got = mask.clone();
            close_and_fill(&mut got, w, h, r);
            let mut want = mask.clone();
            reference::close_and_fill(&mut want, w, h, r);
            assert_eq!(got, want, "{w}×{h}, r = {r}");
        }
    }
}
