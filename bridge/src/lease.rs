//! The operator lease: at most one client commands the rig; everyone else watches. The lease is
//! granted only to a client that presents the operator token, and a second client with the
//! token takes it over (the first is told). Every change bumps a generation number, which the
//! control loop compares with the one a motion command was checked under, so a command checked
//! under a lease that has since changed hands is refused.

use std::fmt;

/// A connection's id, unique for the bridge's lifetime.
pub type ClientId = u64;

/// The operator token. Compared in constant time; never printed by `Debug`.
#[derive(Clone)]
pub struct Token(String);

/// Shortest token accepted from a file or the environment, characters.
pub const MIN_TOKEN_LEN: usize = 8;

/// Entropy a token needs (by [`Token::entropy_bits`]) for a network bind: a generated token's.
pub const STRONG_TOKEN_BITS: f64 = 128.0;

/// Why a token was not accepted.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum TokenError {
    /// Too short to be a secret.
    #[error("the operator token has {len} characters; at least {min} are needed")]
    TooShort {
        /// Its length.
        len: usize,
        /// The minimum.
        min: usize,
    },
    /// The system's random source failed.
    #[error("no random source for the token: {0}")]
    Random(String),
}

impl Token {
    /// A token from a secret (surrounding whitespace removed).
    ///
    /// # Errors
    /// [`TokenError::TooShort`] under [`MIN_TOKEN_LEN`] characters.
    pub fn new(secret: &str) -> Result<Self, TokenError> {
        let secret = secret.trim();
        let len = secret.chars().count();
        if len < MIN_TOKEN_LEN {
            return Err(TokenError::TooShort {
                len,
                min: MIN_TOKEN_LEN,
            });
        }
        Ok(Self(secret.to_owned()))
    }

    /// An upper estimate of the secret's entropy, bits: its length times `log₂` of the
    /// alphabet its characters are drawn from (hex digits 16; else the classes used: lower
    /// case 26, upper case 26, digits 10, anything else 33). A guess can only do better than
    /// this, so a secret under [`STRONG_TOKEN_BITS`] is weak whatever it looks like.
    #[must_use]
    pub fn entropy_bits(&self) -> f64 {
        let s = &self.0;
        let hex = s.chars().all(|c| c.is_ascii_hexdigit());
        let alphabet = if hex {
            16.0
        } else {
            let mut n = 0.0;
            if s.chars().any(|c| c.is_ascii_lowercase()) {
                n += 26.0;
            }
            if s.chars().any(|c| c.is_ascii_uppercase()) {
                n += 26.0;
            }
            if s.chars().any(|c| c.is_ascii_digit()) {
                n += 10.0;
            }
            if s.chars().any(|c| !c.is_ascii_alphanumeric()) {
                n += 33.0;
            }
            f64::max(n, 2.0)
        };
        #[allow(clippy::cast_precision_loss)]
        let len = s.chars().count() as f64;
        len * alphabet.log2()
    }

    /// A fresh random token: 128 bits from the operating system, as 32 hex digits.
    ///
    /// # Errors
    /// [`TokenError::Random`] if the system's random source fails.
    pub fn generate() -> Result<Self, TokenError> {
        let mut bytes = [0_u8; 16];
        getrandom::fill(&mut bytes).map_err(|e| TokenError::Random(e.to_string()))?;
        Ok(Self(bytes.iter().map(|b| format!("{b:02x}")).collect()))
    }

    /// The secret, to print once at start-up or hand to a test client.
    #[must_use]
    pub fn secret(&self) -> &str {
        &self.0
    }

    /// Whether `presented` is this token, in time independent of where they differ.
    #[must_use]
    pub fn matches(&self, presented: &str) -> bool {
        let (a, b) = (self.0.as_bytes(), presented.as_bytes());
        let mut diff = a.len() ^ b.len();
        for (i, &x) in a.iter().enumerate() {
            diff |= usize::from(x ^ b.get(i).copied().unwrap_or(!x));
        }
        diff == 0
    }
}

impl fmt::Debug for Token {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Token(…)")
    }
}

/// Why a lease request was refused.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum LeaseError {
    /// No token in the request or in the connection's URL.
    #[error("the operator token is needed (in acquire_lease or as ?token= in the URL)")]
    NoToken,
    /// A token that is not the operator token.
    #[error("wrong operator token")]
    WrongToken,
}

/// What an accepted request changed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Acquired {
    /// The lease was free.
    Free,
    /// The client already held it.
    Already,
    /// Taken over from this client.
    TakenFrom(ClientId),
}

/// Who holds the operator lease.
#[derive(Debug)]
pub struct Lease {
    token: Token,
    holder: Option<ClientId>,
    generation: u64,
}

impl Lease {
    /// A free lease guarded by `token`.
    #[must_use]
    pub fn new(token: Token) -> Self {
        Self {
            token,
            holder: None,
            generation: 0,
        }
    }

    /// The operator, if any.
    #[must_use]
    pub fn holder(&self) -> Option<ClientId> {
        self.holder
    }

    /// Whether `client` holds the lease.
    #[must_use]
    pub fn is_operator(&self, client: ClientId) -> bool {
        self.holder == Some(client)
    }

    /// Bumped by every change of holder.
    #[must_use]
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Gives the lease to `client` if `presented` is the token, taking it from another holder.
    ///
    /// # Errors
    /// [`LeaseError::NoToken`], [`LeaseError::WrongToken`]; the lease is unchanged.
    pub fn acquire(
        &mut self,
        client: ClientId,
        presented: Option<&str>,
    ) -> Result<Acquired, LeaseError> {
        let presented = presented.ok_or(LeaseError::NoToken)?;
        if !self.token.matches(presented) {
            return Err(LeaseError::WrongToken);
        }
        let outcome = match self.holder {
            Some(c) if c == client => return Ok(Acquired::Already),
            Some(c) => Acquired::TakenFrom(c),
            None => Acquired::Free,
        };
        self.holder = Some(client);
        self.generation += 1;
        Ok(outcome)
    }

    /// Frees the lease if `client` holds it; returns whether it did.
    pub fn release(&mut self, client: ClientId) -> bool {
        if self.holder == Some(client) {
            self.holder = None;
            self.generation += 1;
            true
        } else {
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entropy_estimates_rank_tokens() {
        let generated = Token::generate().unwrap();
        assert!((generated.entropy_bits() - 128.0).abs() < 1e-9);
        assert!(Token::new("password").unwrap().entropy_bits() < 40.0);
        assert!(Token::new("test-operator-token").unwrap().entropy_bits() < STRONG_TOKEN_BITS);
        let long = Token::new("Correct-Horse-Battery-Staple-7-Ladders").unwrap();
        assert!(long.entropy_bits() > STRONG_TOKEN_BITS);
    }

    #[test]
    fn only_the_token_gets_the_lease_and_takes_it_over() {
        let mut lease = Lease::new(Token::new("correct horse").unwrap());
        assert_eq!(lease.acquire(1, None), Err(LeaseError::NoToken));
        assert_eq!(lease.acquire(1, Some("wrong")), Err(LeaseError::WrongToken));
        assert_eq!(
            lease.acquire(1, Some("correct hors")),
            Err(LeaseError::WrongToken)
        );
        assert_eq!(
            lease.acquire(1, Some("correct horsee")),
            Err(LeaseError::WrongToken)
        );
        assert_eq!(lease.holder(), None);
        assert_eq!(lease.acquire(1, Some("correct horse")), Ok(Acquired::Free));
        let g = lease.generation();
        assert_eq!(
            lease.acquire(1, Some("correct horse")),
            Ok(Acquired::Already)
        );
        assert_eq!(lease.generation(), g, "no change, no new generation");
        assert_eq!(lease.acquire(2, Some("nope")), Err(LeaseError::WrongToken));
        assert!(lease.is_operator(1));
        assert_eq!(
            lease.acquire(2, Some("correct horse")),
            Ok(Acquired::TakenFrom(1))
        );
        assert!(lease.is_operator(2) && !lease.is_operator(1));
        assert!(!lease.release(1), "a former holder cannot release");
        assert!(lease.release(2));
        assert_eq!(lease.holder(), None);
        assert!(lease.generation() > g);
    }

    #[test]
    fn tokens_are_checked_and_generated() {
        assert!(matches!(
            Token::new("  short "),
            Err(TokenError::TooShort { len: 5, .. })
        ));
        let a = Token::generate().unwrap();
        let b = Token::generate().unwrap();
        assert_eq!(a.secret().len(), 32);
        assert!(a.secret().chars().all(|c| c.is_ascii_hexdigit()));
        assert_ne!(a.secret(), b.secret());
        assert!(a.matches(a.secret()) && !a.matches(b.secret()));
        assert_eq!(format!("{a:?}"), "Token(…)");
    }
}
