//! Fuzzes the parser of `serve --tokens` files and the access check:
//! arbitrary text must parse or be refused with a message naming a line,
//! never panic; a parsed file answers any dataset id and token.
#![no_main]

use libfuzzer_sys::fuzz_target;
use volstream_server::{Access, Token};

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    match Access::parse(&text) {
        Ok(access) => {
            assert!(access.is_restricted());
            // Ids and tokens from the text itself, so that some match.
            for word in text.split_whitespace().take(8) {
                let _ = access.allows(word, &Token(None));
                let _ = access.allows(word, &Token(Some(word.to_owned())));
                let _ = access.is_public(word);
            }
        }
        Err(e) => assert!(e.starts_with("line "), "{e}"),
    }
});
