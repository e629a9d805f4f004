//! Fixed-capacity containers that live inside shared-memory messages.
//!
//! A message is read from another process's memory, so nothing in it is trusted: a length
//! beyond capacity is clamped when read, never indexed past.

use bytemuck::Zeroable;
use iceoryx2::prelude::ZeroCopySend;

/// Up to `N` items, with a count of the items that did not fit.
#[derive(Debug, Clone, Copy)]
#[repr(C)]
pub struct FixedList<T, const N: usize> {
    len: u32,
    overflow: u32,
    items: [T; N],
}

// SAFETY: a `#[repr(C)]` struct of plain integers and an array of `T`, which is itself
// `ZeroCopySend`: no pointers, no heap, valid in any process's address space.
unsafe impl<T: ZeroCopySend, const N: usize> ZeroCopySend for FixedList<T, N> {}
// SAFETY: all-zero is the empty list; `T: Zeroable` makes the zeroed items valid.
unsafe impl<T: Zeroable, const N: usize> Zeroable for FixedList<T, N> {}

impl<T: Copy, const N: usize> FixedList<T, N> {
    pub const CAPACITY: usize = N;

    /// Appends `item`; when full, counts it as overflow and returns `false`.
    pub fn push(&mut self, item: T) -> bool {
        let len = self.len();
        if len < N {
            self.items[len] = item;
            self.len = (len + 1) as u32;
            true
        } else {
            self.overflow = self.overflow.saturating_add(1);
            false
        }
    }

    pub fn clear(&mut self) {
        self.len = 0;
        self.overflow = 0;
    }

    /// Number of valid items (a corrupt length is clamped to the capacity).
    pub fn len(&self) -> usize {
        (self.len as usize).min(N)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// True when the length field claims more than the capacity: a malformed message.
    pub fn is_corrupt(&self) -> bool {
        self.len as usize > N
    }

    /// Items that did not fit when the message was written.
    pub fn overflow(&self) -> u32 {
        self.overflow
    }

    pub fn as_slice(&self) -> &[T] {
        &self.items[..self.len()]
    }

    pub fn as_mut_slice(&mut self) -> &mut [T] {
        let len = self.len();
        &mut self.items[..len]
    }

    pub fn iter(&self) -> std::slice::Iter<'_, T> {
        self.as_slice().iter()
    }
}

impl<T: Copy + Zeroable, const N: usize> Default for FixedList<T, N> {
    fn default() -> Self {
        Zeroable::zeroed()
    }
}

impl<T: Copy + PartialEq, const N: usize> PartialEq for FixedList<T, N> {
    /// Equal when the valid items and the overflow count are equal (unused slots ignored).
    fn eq(&self, other: &Self) -> bool {
        self.as_slice() == other.as_slice() && self.overflow == other.overflow
    }
}

impl<'a, T: Copy, const N: usize> IntoIterator for &'a FixedList<T, N> {
    type Item = &'a T;
    type IntoIter = std::slice::Iter<'a, T>;
    fn into_iter(self) -> Self::IntoIter {
        self.iter()
    }
}

/// A short UTF-8 name stored NUL-padded in `N` bytes (service and counter names).
#[derive(Clone, Copy, PartialEq, Eq)]
#[repr(C)]
pub struct FixedStr<const N: usize> {
    bytes: [u8; N],
}

// SAFETY: a byte array.
unsafe impl<const N: usize> ZeroCopySend for FixedStr<N> {}
// SAFETY: all-zero is the empty string.
unsafe impl<const N: usize> Zeroable for FixedStr<N> {}

impl<const N: usize> FixedStr<N> {
    /// Stores `s`, cut at a character boundary to fit.
    pub fn new(s: &str) -> Self {
        let mut bytes = [0u8; N];
        let mut end = s.len().min(N);
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        bytes[..end].copy_from_slice(&s.as_bytes()[..end]);
        Self { bytes }
    }

    /// The stored text; invalid UTF-8 from a corrupt message reads as the valid prefix.
    pub fn as_str(&self) -> &str {
        let end = self.bytes.iter().position(|&b| b == 0).unwrap_or(N);
        match std::str::from_utf8(&self.bytes[..end]) {
            Ok(s) => s,
            Err(e) => std::str::from_utf8(&self.bytes[..e.valid_up_to()]).unwrap_or(""),
        }
    }
}

impl<const N: usize> Default for FixedStr<N> {
    fn default() -> Self {
        Self { bytes: [0; N] }
    }
}

impl<const N: usize> std::fmt::Debug for FixedStr<N> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn push_beyond_capacity_counts_overflow() {
        let mut l = FixedList::<u32, 2>::default();
        assert!(l.push(1));
        assert!(l.push(2));
        assert!(!l.push(3));
        assert_eq!(l.as_slice(), &[1, 2]);
        assert_eq!(l.overflow(), 1);
    }

    #[test]
    fn corrupt_length_is_clamped() {
        let l = FixedList::<u32, 2> {
            len: 1000,
            ..Default::default()
        };
        assert!(l.is_corrupt());
        assert_eq!(l.len(), 2);
    }

    #[test]
    fn fixed_str_cuts_at_char_boundary() {
        let s = FixedStr::<4>::new("abé!");
        assert_eq!(s.as_str(), "abé");
        assert_eq!(FixedStr::<8>::new("tracker").as_str(), "tracker");
    }
}
