//! Small statistics shared by the perception stages.

/// The median as the perception stages take it: `values` sorted in place by
/// [`f32::total_cmp`] (so NaNs sort to the ends by their sign, not skipped), then the element at
/// `len / 2` (the upper of the two middle ones for an even count); `None` when empty.
pub fn median(values: &mut [f32]) -> Option<f32> {
    values.sort_by(|a, b| a.total_cmp(b));
    values.get(values.len() / 2).copied()
}

#[cfg(test)]
mod tests {
    use super::*;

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
