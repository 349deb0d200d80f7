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
fn box_filter(mask: &[bool], w: usize, h: usize, r: usize, grow: bool) -> Vec<bool> {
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
