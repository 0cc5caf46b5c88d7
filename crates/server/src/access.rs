//! Per-dataset access tokens (`volstream serve --tokens FILE`).
//!
//! The file has one rule per line: a token, then the dataset ids it opens
//! (`*` in an id matches any run of characters). A token of `-` opens its
//! datasets to everyone. Blank lines and lines starting with `#` are
//! skipped:
//!
//! ```text
//! # token                            datasets
//! 9f2c4e1a7b3d5f6e8a0b1c2d3e4f5a6b   ct_chest*  mri~study_7~*
//! -                                  ct_head_headsq_vtkjs_64x64x93_int16
//! ```
//!
//! A request presents its token as `Authorization: Bearer TOKEN` or as the
//! query parameter `token=TOKEN` (for `<img>` and links). Without a tokens
//! file every dataset is open; with one, a dataset no rule opens to the
//! request is answered exactly as an unknown id is (404, and absent from
//! `GET /api/datasets`), so that its existence is not revealed. Tokens are
//! at least 16 characters of `A-Z a-z 0-9 . _ ~ -` and are compared in time
//! independent of where they differ.

use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use std::convert::Infallible;
use std::path::Path;

/// Shortest token accepted.
pub const MIN_TOKEN_LEN: usize = 16;

/// Which datasets each token opens; see the module docs.
#[derive(Clone, Debug, Default)]
pub struct Access {
    /// `None`: no tokens file, everything open.
    rules: Option<Vec<Rule>>,
}

#[derive(Clone, Debug)]
struct Rule {
    /// `None` for `-` (everyone).
    token: Option<String>,
    patterns: Vec<String>,
}

impl Access {
    /// Every dataset open to every request (no tokens file).
    pub fn open() -> Access {
        Access::default()
    }

    /// True when some dataset may need a token.
    pub fn is_restricted(&self) -> bool {
        self.rules.is_some()
    }

    /// Parses the text of a tokens file.
    ///
    /// # Errors
    /// A message naming the line and what is wrong with it.
    pub fn parse(text: &str) -> Result<Access, String> {
        let mut rules = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let mut words = line.split_whitespace();
            let token = words.next().unwrap_or_default();
            let patterns: Vec<String> = words.map(str::to_owned).collect();
            let at = n + 1;
            if patterns.is_empty() {
                return Err(format!(
                    "line {at}: a token needs the dataset ids it opens after it"
                ));
            }
            let token = if token == "-" {
                None
            } else {
                if token.len() < MIN_TOKEN_LEN || !token.bytes().all(token_byte) {
                    return Err(format!(
                        "line {at}: a token is at least {MIN_TOKEN_LEN} characters of A-Z a-z 0-9 . _ ~ - (or - for everyone)"
                    ));
                }
                Some(token.to_owned())
            };
            rules.push(Rule { token, patterns });
        }
        Ok(Access { rules: Some(rules) })
    }

    /// Reads a tokens file.
    ///
    /// # Errors
    /// A message naming the file (and the line) and what is wrong.
    pub fn load(path: &Path) -> Result<Access, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        Access::parse(&text).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// Whether a request presenting `token` may see dataset `id`.
    pub fn allows(&self, id: &str, token: &Token) -> bool {
        let Some(rules) = &self.rules else {
            return true;
        };
        rules.iter().any(|r| {
            let holds = match (&r.token, &token.0) {
                (None, _) => true,
                (Some(want), Some(got)) => same(want.as_bytes(), got.as_bytes()),
                (Some(_), None) => false,
            };
            holds && r.patterns.iter().any(|p| matches(p, id))
        })
    }

    /// Whether dataset `id` is open to every request.
    pub fn is_public(&self, id: &str) -> bool {
        self.allows(id, &Token(None))
    }
}

fn token_byte(b: u8) -> bool {
    b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'~' | b'-')
}

/// Equal bytes, compared without stopping at the first difference.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// `pattern` (with `*` for any run of characters) matches all of `id`.
fn matches(pattern: &str, id: &str) -> bool {
    let (p, s) = (pattern.as_bytes(), id.as_bytes());
    let (mut i, mut j) = (0, 0);
    // The last `*` seen and where in `id` its match ends so far.
    let mut star: Option<(usize, usize)> = None;
    while j < s.len() {
        if i < p.len() && p[i] == b'*' {
            star = Some((i, j));
            i += 1;
        } else if i < p.len() && p[i] == s[j] {
            i += 1;
            j += 1;
        } else if let Some((si, sj)) = star {
            i = si + 1;
            j = sj + 1;
            star = Some((si, sj + 1));
        } else {
            return false;
        }
    }
    p[i..].iter().all(|&c| c == b'*')
}

/// A query value with its `%XX` escapes decoded (a token's characters
/// need none, but a client may escape `~`); a malformed escape is kept as
/// it is, and then matches no token.
fn percent_decoded(v: &str) -> String {
    let b = v.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        let hex = |c: u8| (c as char).to_digit(16);
        match (
            b[i],
            b.get(i + 1).copied().and_then(hex),
            b.get(i + 2).copied().and_then(hex),
        ) {
            (b'%', Some(h), Some(l)) => {
                out.push((h * 16 + l) as u8);
                i += 3;
            }
            (c, _, _) => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// The token a request presents: `Authorization: Bearer TOKEN`, else the
/// query parameter `token`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Token(pub Option<String>);

impl<S: Send + Sync> FromRequestParts<S> for Token {
    type Rejection = Infallible;

    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, Self::Rejection> {
        let bearer = parts
            .headers
            .get(axum::http::header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))
            .map(|t| t.trim().to_owned());
        let query = || {
            parts.uri.query().and_then(|q| {
                q.split('&')
                    .find_map(|kv| kv.strip_prefix("token="))
                    .map(percent_decoded)
            })
        };
        Ok(Token(bearer.or_else(query)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T1: &str = "0123456789abcdef-one";
    const T2: &str = "0123456789abcdef-two";

    fn token(t: &str) -> Token {
        Token(Some(t.to_owned()))
    }

    #[test]
    fn rules_open_what_they_name() {
        let a = Access::parse(&format!(
            "# comment\n\n{T1} ct_* mri~a\n{T2} *\n- public_one  pub*lic\n"
        ))
        .unwrap();
        assert!(a.allows("ct_chest", &token(T1)));
        assert!(a.allows("mri~a", &token(T1)));
        assert!(!a.allows("mri~ab", &token(T1)));
        assert!(!a.allows("head", &token(T1)));
        assert!(a.allows("head", &token(T2)));
        assert!(!a.allows("ct_chest", &Token(None)));
        assert!(!a.allows("ct_chest", &token("0123456789abcdef-one-x")));
        assert!(a.allows("public_one", &Token(None)));
        assert!(a.allows("pubXYZlic", &token(T1)));
        assert!(a.is_public("public_one") && !a.is_public("head"));
        assert!(a.is_restricted());
        let open = Access::open();
        assert!(!open.is_restricted() && open.allows("anything", &Token(None)));
        // A file with no rules opens nothing.
        assert!(!Access::parse("# nothing\n")
            .unwrap()
            .allows("x", &token(T1)));
    }

    #[test]
    fn bad_lines_are_named() {
        for (text, line) in [
            ("short ct_*\n", "line 1"),
            (&format!("# ok\n{T1}\n") as &str, "line 2"),
            ("0123456789abcdef/slash ct\n", "line 1"),
        ] {
            let e = Access::parse(text).unwrap_err();
            assert!(e.starts_with(line), "{e}");
        }
    }

    #[test]
    fn query_tokens_are_unescaped() {
        assert_eq!(percent_decoded("abc%7Edef%7e"), "abc~def~");
        assert_eq!(percent_decoded("a%zzb%4"), "a%zzb%4");
        assert_eq!(percent_decoded("plain-token"), "plain-token");
    }

    #[test]
    fn wildcards() {
        for (p, s, want) in [
            ("*", "", true),
            ("*", "abc", true),
            ("a*c", "abc", true),
            ("a*c", "abcc", true),
            ("a*c", "abcd", false),
            ("*b*", "abc", true),
            ("**", "x", true),
            ("abc", "abc", true),
            ("abc", "ab", false),
            ("a*b*c", "a-b-x-c", true),
            ("a*b*c", "acb", false),
        ] {
            assert_eq!(matches(p, s), want, "{p} ~ {s}");
        }
    }

    proptest::proptest! {
        /// Any text parses or is refused naming a line; what parses opens
        /// a dataset to a token only through a rule naming both.
        #[test]
        fn any_text_parses_or_names_its_line(
            text in "[a-z0-9_*#\\- \n]{0,120}",
            id in "[a-z_]{0,6}",
            t in "[a-z0-9_-]{0,20}",
        ) {
            match Access::parse(&text) {
                Err(e) => proptest::prop_assert!(e.starts_with("line "), "{}", e),
                Ok(a) => {
                    let token = Token(Some(t.clone()));
                    let want = text.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#')).any(|l| {
                        let mut w = l.split_whitespace();
                        let tok = w.next().unwrap_or_default();
                        (tok == "-" || tok == t) && w.any(|p| matches(p, &id))
                    });
                    proptest::prop_assert_eq!(a.allows(&id, &token), want);
                }
            }
        }

        /// The matcher agrees with a plain recursive definition.
        #[test]
        fn wildcard_matching_follows_the_definition(p in "[ab*]{0,6}", s in "[ab]{0,8}") {
            fn reference(p: &[u8], s: &[u8]) -> bool {
                match p.split_first() {
                    None => s.is_empty(),
                    Some((b'*', rest)) => (0..=s.len()).any(|k| reference(rest, &s[k..])),
                    Some((c, rest)) => s.first() == Some(c) && reference(rest, &s[1..]),
                }
            }
            proptest::prop_assert_eq!(matches(&p, &s), reference(p.as_bytes(), s.as_bytes()));
        }
    }
}
