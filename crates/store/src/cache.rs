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
//!
//! Decodes that need a packet another decode is decoding at that moment
//! wait for it instead of decoding it too (the first requests for a plane
//! of a cold cache all need the same packets): [`DecodedCache::lookup`]
//! hands the first a [`Claim`] and the others the [`Flight`] to wait for.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;
use volstream_codec::{Coeffs, PacketHeader};

/// How long a decode waits for another's packet before decoding it
/// itself: a safety net, decoding a packet takes milliseconds.
const WAIT_LIMIT: Duration = Duration::from_secs(30);

/// What an entry costs besides its coefficients (header, map entries).
const ENTRY_OVERHEAD: usize = 128;

/// Which store and which packet of it.
type Key = (u64, usize);

/// A decoded packet as the cache hands it out.
type Held = (PacketHeader, Arc<Coeffs>);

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
    /// Packets being decoded now, by the holder of their [`Claim`].
    inflight: HashMap<Key, Arc<Flight>>,
    /// Entries by last use, least recent first.
    order: BTreeMap<u64, Key>,
    clock: u64,
    bytes: usize,
    hits: u64,
    misses: u64,
    waits: u64,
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
    /// Lookups that waited for another decode of the same packet.
    pub waits: u64,
}

/// What [`DecodedCache::lookup`] found.
pub(crate) enum Lookup<'a> {
    /// The packet, decoded.
    Hit(PacketHeader, Arc<Coeffs>),
    /// Neither held nor being decoded: the caller decodes it and
    /// [`Claim::complete`]s the claim (dropping it unfinished lets the
    /// waiters decode it themselves).
    Claimed(Claim<'a>),
    /// Being decoded by another caller: [`Flight::wait`] for it.
    Wait(Arc<Flight>),
}

/// A decode of one packet in progress.
pub(crate) struct Flight {
    /// `None` while running, then the packet (`None` if the decode failed).
    state: Mutex<Option<Option<Held>>>,
    done: Condvar,
}

impl Flight {
    /// The packet once its decoder completes its claim; `None` when that
    /// decode failed or took longer than [`WAIT_LIMIT`] (the caller then
    /// decodes it itself).
    pub(crate) fn wait(&self) -> Option<Held> {
        let state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        let (state, _) = self
            .done
            .wait_timeout_while(state, WAIT_LIMIT, |s| s.is_none())
            .unwrap_or_else(|e| e.into_inner());
        state.clone().flatten()
    }
}

/// The right and duty to decode one packet for the cache; see [`Lookup`].
pub(crate) struct Claim<'a> {
    cache: &'a DecodedCache,
    key: Key,
    flight: Arc<Flight>,
}

impl Claim<'_> {
    /// Keeps the decoded packet and hands it to the decodes waiting for it.
    pub(crate) fn complete(self, header: PacketHeader, coeffs: Arc<Coeffs>) {
        self.cache
            .put(self.key.0, self.key.1, header, coeffs.clone());
        self.finish(Some((header, coeffs)));
    }

    fn finish(&self, result: Option<Held>) {
        {
            // Ours unless finished before (a completed claim is dropped
            // too) and claimed anew since.
            let mut inner = self.cache.lock();
            if inner
                .inflight
                .get(&self.key)
                .is_some_and(|f| Arc::ptr_eq(f, &self.flight))
            {
                inner.inflight.remove(&self.key);
            }
        }
        let mut state = self.flight.state.lock().unwrap_or_else(|e| e.into_inner());
        if state.is_none() {
            *state = Some(result);
        }
        self.flight.done.notify_all();
    }
}

impl Drop for Claim<'_> {
    fn drop(&mut self) {
        // Completed claims have set the state already; this wakes the
        // waiters of a decode that failed or was abandoned.
        self.finish(None);
    }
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
    #[cfg(test)]
    pub(crate) fn get(&self, store: u64, index: usize) -> Option<Held> {
        match self.lookup(store, index) {
            Lookup::Hit(h, c) => Some((h, c)),
            _ => None,
        }
    }

    /// The packet `index` of store `store` if held (it becomes the most
    /// recently used), else a claim to decode it, or the decode of it in
    /// progress to wait for.
    pub(crate) fn lookup(&self, store: u64, index: usize) -> Lookup<'_> {
        let key = (store, index);
        let mut g = self.lock();
        let inner = &mut *g;
        inner.clock += 1;
        let now = inner.clock;
        if let Some(e) = inner.entries.get_mut(&key) {
            inner.order.remove(&e.used);
            e.used = now;
            inner.order.insert(now, key);
            inner.hits += 1;
            return Lookup::Hit(e.header, e.coeffs.clone());
        }
        if let Some(f) = inner.inflight.get(&key) {
            inner.waits += 1;
            return Lookup::Wait(f.clone());
        }
        inner.misses += 1;
        let flight = Arc::new(Flight {
            state: Mutex::new(None),
            done: Condvar::new(),
        });
        inner.inflight.insert(key, flight.clone());
        Lookup::Claimed(Claim {
            cache: self,
            key,
            flight,
        })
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
            waits: g.waits,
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
    fn a_decode_in_flight_is_waited_for_and_a_failed_one_lets_the_waiter_decode() {
        let cache = DecodedCache::new(1 << 20);
        let Lookup::Claimed(claim) = cache.lookup(1, 4) else {
            panic!("first lookup claims");
        };
        let Lookup::Wait(flight) = cache.lookup(1, 4) else {
            panic!("second lookup waits");
        };
        let waiter = std::thread::spawn(move || flight.wait());
        claim.complete(header(4), coeffs());
        let (h, c) = waiter.join().unwrap().expect("the claimant's packet");
        assert_eq!((h, c.len()), (header(4), 1000));
        assert!(matches!(cache.lookup(1, 4), Lookup::Hit(..)));
        // A claim dropped unfinished (its decode failed) wakes the waiters
        // empty-handed, and the next lookup claims again.
        let Lookup::Claimed(claim) = cache.lookup(1, 5) else {
            panic!("claims");
        };
        let Lookup::Wait(flight) = cache.lookup(1, 5) else {
            panic!("waits");
        };
        let waiter = std::thread::spawn(move || flight.wait());
        drop(claim);
        assert!(waiter.join().unwrap().is_none());
        assert!(matches!(cache.lookup(1, 5), Lookup::Claimed(_)));
        let s = cache.stats();
        assert_eq!((s.hits, s.misses, s.waits), (1, 3, 2));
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
