//! The reorder buffer: results that arrive out of step order (workers finish unevenly) are held
//! in a `BTreeMap` keyed by step and handed on strictly in step order, one place for it all.
//!
//! Every step number from 0 must be inserted exactly once (a result or a skip notice); the buffer
//! releases step `k` once steps `0..=k` have all arrived. [`Reorder::drain_rest`] hands on what is
//! left at the end (only after a hole, which a correct run never leaves).

use std::collections::BTreeMap;

/// Reassembles items keyed by a consecutive step number into step order.
#[derive(Debug)]
pub(crate) struct Reorder<T> {
    pending: BTreeMap<u64, T>,
    next: u64,
}

impl<T> Default for Reorder<T> {
    fn default() -> Self {
        Self::new()
    }
}

/// An item offered twice for one step (a bug upstream); the second is handed back.
#[derive(Debug, PartialEq, Eq)]
pub(crate) struct DuplicateStep<T> {
    /// The step.
    pub step: u64,
    /// The second item.
    pub item: T,
}

impl<T> Reorder<T> {
    /// An empty buffer expecting step 0.
    pub fn new() -> Self {
        Self {
            pending: BTreeMap::new(),
            next: 0,
        }
    }

    /// Inserts the item of `step`. Steps already released or already waiting are refused.
    pub fn insert(&mut self, step: u64, item: T) -> Result<(), DuplicateStep<T>> {
        if step < self.next || self.pending.contains_key(&step) {
            return Err(DuplicateStep { step, item });
        }
        self.pending.insert(step, item);
        Ok(())
    }

    /// The next item in step order, if it has arrived.
    pub fn pop_ready(&mut self) -> Option<(u64, T)> {
        let item = self.pending.remove(&self.next)?;
        let step = self.next;
        self.next += 1;
        Some((step, item))
    }

    /// The step the buffer waits for.
    pub fn next_step(&self) -> u64 {
        self.next
    }

    /// Items waiting (behind a hole).
    pub fn waiting(&self) -> usize {
        self.pending.len()
    }

    /// Everything still waiting, in step order; the buffer then expects the step after the last.
    pub fn drain_rest(&mut self) -> Vec<(u64, T)> {
        let rest: Vec<(u64, T)> = std::mem::take(&mut self.pending).into_iter().collect();
        if let Some((last, _)) = rest.last() {
            self.next = last + 1;
        }
        rest
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ready(r: &mut Reorder<char>) -> Vec<(u64, char)> {
        std::iter::from_fn(|| r.pop_ready()).collect()
    }

    #[test]
    fn in_order_items_pass_straight_through() {
        let mut r = Reorder::new();
        for (k, c) in "abc".chars().enumerate() {
            r.insert(k as u64, c).unwrap();
            assert_eq!(ready(&mut r), vec![(k as u64, c)]);
        }
        assert_eq!(r.next_step(), 3);
        assert_eq!(r.waiting(), 0);
    }

    #[test]
    fn out_of_order_items_wait_for_the_hole_then_come_out_in_order() {
        let mut r = Reorder::new();
        r.insert(2, 'c').unwrap();
        r.insert(1, 'b').unwrap();
        assert_eq!(ready(&mut r), vec![]);
        assert_eq!(r.waiting(), 2);
        r.insert(0, 'a').unwrap();
        assert_eq!(ready(&mut r), vec![(0, 'a'), (1, 'b'), (2, 'c')]);
        r.insert(4, 'e').unwrap();
        assert_eq!(ready(&mut r), vec![]);
        r.insert(3, 'd').unwrap();
        assert_eq!(ready(&mut r), vec![(3, 'd'), (4, 'e')]);
    }

    #[test]
    fn a_step_offered_twice_is_refused() {
        let mut r = Reorder::new();
        r.insert(0, 'a').unwrap();
        assert_eq!(ready(&mut r).len(), 1);
        assert_eq!(r.insert(0, 'x'), Err(DuplicateStep { step: 0, item: 'x' }));
        r.insert(5, 'f').unwrap();
        assert_eq!(r.insert(5, 'y').unwrap_err().step, 5);
    }

    #[test]
    fn drain_rest_hands_on_what_waits_behind_a_hole() {
        let mut r = Reorder::new();
        r.insert(3, 'd').unwrap();
        r.insert(1, 'b').unwrap();
        assert_eq!(r.drain_rest(), vec![(1, 'b'), (3, 'd')]);
        assert_eq!(r.next_step(), 4);
        assert!(r.drain_rest().is_empty());
    }

    #[test]
    fn a_reversed_stream_comes_out_sorted() {
        let mut r = Reorder::new();
        let mut out = Vec::new();
        for k in (0..100u64).rev() {
            r.insert(k, k as u8 as char).unwrap();
            out.extend(ready(&mut r));
        }
        assert_eq!(out.len(), 100);
        assert!(out.iter().enumerate().all(|(i, (k, _))| *k == i as u64));
    }
}
