//! A classic CAN 2.0 data frame: an 11- or 29-bit identifier and up to eight bytes.

use core::fmt;

/// The largest 11-bit (CAN 2.0A) identifier.
pub const MAX_STANDARD_ID: u32 = 0x7FF;
/// The largest 29-bit (CAN 2.0B) identifier.
pub const MAX_EXTENDED_ID: u32 = 0x1FFF_FFFF;

/// Why a frame could not be built.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// The identifier does not fit its format.
    #[error("CAN id {id:#x} does not fit a {} identifier", if *.extended { "29-bit" } else { "11-bit" })]
    Id {
        /// The identifier given.
        id: u32,
        /// Whether it was meant as a 29-bit identifier.
        extended: bool,
    },
    /// More than eight data bytes.
    #[error("{len} data bytes: a classic CAN frame carries at most 8")]
    Length {
        /// The number of bytes given.
        len: usize,
    },
}

/// A classic CAN data frame (no remote or error frames: none of the rig's protocols use them).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanFrame {
    id: u32,
    extended: bool,
    len: u8,
    data: [u8; 8],
}

impl CanFrame {
    /// A frame with an 11-bit identifier.
    ///
    /// # Errors
    /// [`FrameError`] if `id > 0x7FF` or `data` is longer than 8 bytes.
    pub fn new(id: u32, data: &[u8]) -> Result<Self, FrameError> {
        Self::with_format(id, false, data)
    }

    /// A frame with a 29-bit identifier.
    ///
    /// # Errors
    /// [`FrameError`] if `id > 0x1FFF_FFFF` or `data` is longer than 8 bytes.
    pub fn new_extended(id: u32, data: &[u8]) -> Result<Self, FrameError> {
        Self::with_format(id, true, data)
    }

    /// A frame with either identifier format.
    ///
    /// # Errors
    /// [`FrameError`] if the identifier does not fit the format or `data` is longer than 8 bytes.
    pub fn with_format(id: u32, extended: bool, data: &[u8]) -> Result<Self, FrameError> {
        let max = if extended {
            MAX_EXTENDED_ID
        } else {
            MAX_STANDARD_ID
        };
        if id > max {
            return Err(FrameError::Id { id, extended });
        }
        if data.len() > 8 {
            return Err(FrameError::Length { len: data.len() });
        }
        let mut bytes = [0u8; 8];
        bytes[..data.len()].copy_from_slice(data);
        #[allow(clippy::cast_possible_truncation)]
        let len = data.len() as u8;
        Ok(Self {
            id,
            extended,
            len,
            data: bytes,
        })
    }

    /// The identifier.
    #[must_use]
    pub fn id(&self) -> u32 {
        self.id
    }

    /// Whether the identifier is 29-bit.
    #[must_use]
    pub fn is_extended(&self) -> bool {
        self.extended
    }

    /// The data bytes (0 to 8 of them).
    #[must_use]
    pub fn data(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }

    /// The data length code: the number of data bytes.
    #[must_use]
    pub fn len(&self) -> usize {
        usize::from(self.len)
    }

    /// Whether the frame carries no data.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl fmt::Debug for CanFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

/// `candump`'s compact form: `123#DEADBEEF` (three hex digits for 11-bit ids, eight for 29-bit).
impl fmt::Display for CanFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.extended {
            write!(f, "{:08X}#", self.id)?;
        } else {
            write!(f, "{:03X}#", self.id)?;
        }
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builds_and_prints_like_candump() {
        let f = CanFrame::new(0x123, &[0xDE, 0xAD]).unwrap();
        assert_eq!(f.to_string(), "123#DEAD");
        assert_eq!(f.len(), 2);
        let e = CanFrame::new_extended(0x1ABC_DEF0, &[]).unwrap();
        assert_eq!(e.to_string(), "1ABCDEF0#");
        assert!(e.is_empty());
    }

    #[test]
    fn refuses_bad_ids_and_lengths() {
        assert_eq!(
            CanFrame::new(0x800, &[]),
            Err(FrameError::Id {
                id: 0x800,
                extended: false
            })
        );
        assert!(CanFrame::new_extended(0x2000_0000, &[]).is_err());
        assert_eq!(
            CanFrame::new(1, &[0; 9]),
            Err(FrameError::Length { len: 9 })
        );
    }
}
