//! Small statistics shared by the perception stages.

/// The median as the perception stages take it: `values` sorted in place by
/// [`f32::total_cmp`] (so NaNs sort to the ends by their sign, not skipped), then the element at
/// `len / 2` (the upper of the two middle ones for an even count); `None` when empty.
pub fn median(values: &mut [f32]) -> Option<f32> {
    values.sort_by(|a, b| a.total_cmp(b));
    values.get(values.len() / 2).copied()
}

/// The same value as [`median`] without sorting: `values` are only partitioned around it
/// (linear time), for callers that need the value alone.
pub fn median_value(values: &mut [f32]) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    let mid = values.len() / 2;
    Some(*values.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_value_is_the_sorted_median() {
        let base = [3.0f32, -1.0, 7.5, 2.0, 2.0, f32::NAN, 9.0, -4.0];
        for n in 0..=base.len() {
            let (mut a, mut b) = (base[..n].to_vec(), base[..n].to_vec());
            let (x, y) = (median(&mut a), median_value(&mut b));
            assert_eq!(x.map(f32::to_bits), y.map(f32::to_bits), "first {n} values");
        }
    }

    #[test]
    fn median_is_the_upper_middle_and_sorts_in_place() {
        assert_eq!(median(&mut []), None);
        assert_eq!(median(&mut [3.0]), Some(3.0));
        let mut even = [4.0, 1.0, 3.0, 2.0];
        assert_eq!(median(&mut even), Some(3.0));
        assert_eq!(even, [1.0, 2.0, 3.0, 4.0]);
        // NaN (positive) sorts last: the middle of [1, 2, NaN] is 2.
        assert_eq!(median(&mut [f32::NAN, 2.0, 1.0]), Some(2.0));
    }
}
