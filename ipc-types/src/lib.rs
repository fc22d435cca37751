//! aidnav-ipc: the fixed-size messages that aidnav's real-time processes exchange through
//! iceoryx2 shared memory.
//!
//! Every payload is `#[repr(C)]`, pointer-free and `Copy`, starts with a [`Header`] (sequence
//! number and timestamp), and has its size checked at compile time so that a layout change
//! is a deliberate, versioned act. Conversions to and from `aidnav-core` types live outside
//! this crate (the services), so that the message layout does not depend on the navigation
//! core's internals.

/// Common header of every message.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Header {
    /// Per-stream sequence number, starting at 0 and increasing by one per message; a
    /// subscriber that sees a jump knows how many messages it lost.
    pub seq: u64,
    /// Time of validity of the payload [ns] on the mission clock.
    pub t_ns: i64,
}

const _: () = assert!(core::mem::size_of::<Header>() == 16);

impl Header {
    /// Number of messages missing between `self` and the next received header `next`
    /// (0 when `next` follows directly; `None` when `next` is not later than `self`).
    pub fn gap_to(&self, next: &Header) -> Option<u64> {
        next.seq.checked_sub(self.seq)?.checked_sub(1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_are_counted() {
        let h = |seq| Header { seq, t_ns: 0 };
        assert_eq!(h(4).gap_to(&h(5)), Some(0));
        assert_eq!(h(4).gap_to(&h(9)), Some(4));
        assert_eq!(h(4).gap_to(&h(4)), None);
        assert_eq!(h(4).gap_to(&h(2)), None);
    }
}
