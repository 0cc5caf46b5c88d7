//! Decoded packets kept between decodes, within a byte budget.
//!
//! A server cuts slices and sub-volumes from the same stores request after
//! request; a slice of a codec-2 store decodes every packet the plane
//! crosses (about half of the CT chest's for an axial plane), and the next
//! slice a viewer asks for usually crosses the same ones. A
//! [`DecodedCache`] keeps their coefficients, shared with the
//! reconstructors that use them (no copy), and drops the least recently
//! used when the budget is exceeded. One cache can serve many stores
//! ([`crate::Store::with_decoded_cache`] gives each its own key space).

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};
use volstream_codec::{Coeffs, PacketHeader};

/// What an entry costs besides its coefficients (header, map entries).
const ENTRY_OVERHEAD: usize = 128;

/// Which store and which packet of it.
type Key = (u64, usize);

struct Entry {
    header: PacketHeader,
    coeffs: Arc<Coeffs>,
    bytes: usize,
    /// The use counter at the last use (the key of `order`).
    used: u64,
}

#[derive(Default)]
struct Inner {
    entries: HashMap<Key, Entry>,
    /// Entries by last use, least recent first.
    order: BTreeMap<u64, Key>,
    clock: u64,
    bytes: usize,
    hits: u64,
    misses: u64,
}

/// A byte-bounded, least-recently-used cache of decoded packets; see the
/// module docs. Safe to share between threads.
pub struct DecodedCache {
    budget: usize,
    inner: Mutex<Inner>,
}

/// What a [`DecodedCache`] holds and how it has served.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CacheStats {
    /// Packets held.
    pub entries: usize,
    /// Bytes held (coefficients and bookkeeping).
    pub bytes: usize,
    /// The budget.
    pub budget: usize,
    /// Lookups that found their packet.
    pub hits: u64,
    /// Lookups that did not.
    pub misses: u64,
}

impl DecodedCache {
    /// A cache of at most `budget` bytes (0: keeps nothing).
    pub fn new(budget: usize) -> DecodedCache {
        DecodedCache {
            budget,
            inner: Mutex::new(Inner::default()),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        // A panic elsewhere while holding the lock leaves consistent maps
        // (every update below is completed before it returns).
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The packet `index` of store `store`, if held (it becomes the most
    /// recently used).
    pub(crate) fn get(&self, store: u64, index: usize) -> Option<(PacketHeader, Arc<Coeffs>)> {
        let mut g = self.lock();
        let inner = &mut *g;
        inner.clock += 1;
        let now = inner.clock;
        match inner.entries.get_mut(&(store, index)) {
            Some(e) => {
                inner.order.remove(&e.used);
                e.used = now;
                inner.order.insert(now, (store, index));
                inner.hits += 1;
                Some((e.header, e.coeffs.clone()))
            }
            None => {
                inner.misses += 1;
                None
            }
        }
    }

    /// Keeps packet `index` of store `store`, then drops the least recently
    /// used packets until the budget holds. A packet larger than the whole
    /// budget is not kept.
    pub(crate) fn put(&self, store: u64, index: usize, header: PacketHeader, coeffs: Arc<Coeffs>) {
        let bytes = coeffs.heap_bytes() + ENTRY_OVERHEAD;
        if bytes > self.budget {
            return;
        }
        let mut g = self.lock();
        let inner = &mut *g;
        inner.clock += 1;
        let used = inner.clock;
        let entry = Entry {
            header,
            coeffs,
            bytes,
            used,
        };
        if let Some(old) = inner.entries.insert((store, index), entry) {
            inner.order.remove(&old.used);
            inner.bytes -= old.bytes;
        }
        inner.order.insert(used, (store, index));
        inner.bytes += bytes;
        while inner.bytes > self.budget {
            let Some((_, key)) = inner.order.pop_first() else {
                break;
            };
            if let Some(e) = inner.entries.remove(&key) {
                inner.bytes -= e.bytes;
            }
        }
    }

    /// What the cache holds now and its hits and misses so far.
    pub fn stats(&self) -> CacheStats {
        let g = self.lock();
        CacheStats {
            entries: g.entries.len(),
            bytes: g.bytes,
            budget: self.budget,
            hits: g.hits,
            misses: g.misses,
        }
    }
}

impl std::fmt::Debug for DecodedCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_tuple("DecodedCache").field(&self.stats()).finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use volstream_codec::{Codec, PacketKey, PacketKind};

    fn header(i: usize) -> PacketHeader {
        PacketHeader {
            key: PacketKey {
                kind: PacketKind::Detail,
                level: 1,
                brick: [i as u32, 0, 0],
            },
            codec: Codec::ZstdPlanes,
            components: 1,
            odd_mask: 0,
            param: 1,
            extent: [1, 1, 1],
            count: 1000,
            payload_len: 0,
        }
    }

    fn coeffs() -> Arc<Coeffs> {
        Arc::new(Coeffs::I8(vec![1; 1000]))
    }

    #[test]
    fn keeps_within_its_budget_dropping_the_least_recently_used() {
        let per = 1000 + ENTRY_OVERHEAD;
        let cache = DecodedCache::new(3 * per);
        for i in 0..3 {
            cache.put(7, i, header(i), coeffs());
        }
        assert_eq!(cache.stats().entries, 3);
        // Packet 0 used again: packet 1 is now the least recent.
        assert!(cache.get(7, 0).is_some());
        cache.put(7, 3, header(3), coeffs());
        let s = cache.stats();
        assert_eq!((s.entries, s.bytes), (3, 3 * per));
        assert!(cache.get(7, 1).is_none(), "least recently used dropped");
        for i in [0, 2, 3] {
            let (h, c) = cache.get(7, i).expect("kept");
            assert_eq!(h, header(i));
            assert_eq!(c.len(), 1000);
        }
        // Another store's packet of the same index is another entry.
        assert!(cache.get(8, 0).is_none());
        let s = cache.stats();
        assert_eq!((s.hits, s.misses), (4, 2));
    }

    #[test]
    fn replacing_an_entry_counts_it_once_and_oversized_ones_are_not_kept() {
        let per = 1000 + ENTRY_OVERHEAD;
        let cache = DecodedCache::new(2 * per);
        cache.put(1, 5, header(5), coeffs());
        cache.put(1, 5, header(5), coeffs());
        assert_eq!(cache.stats().bytes, per);
        cache.put(1, 6, header(6), Arc::new(Coeffs::I8(vec![0; 10 * per])));
        assert_eq!(cache.stats().entries, 1);
        let none = DecodedCache::new(0);
        none.put(1, 5, header(5), coeffs());
        assert_eq!(none.stats().entries, 0);
    }
}
