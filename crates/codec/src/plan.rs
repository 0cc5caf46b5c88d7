//! ROI planning: which packets, in which order, reconstruct a box at a level.

use crate::geometry::{Geometry, PacketKey, PacketKind};
use crate::manifest::Manifest;
use volstream_volume::{Box3, RoiError};

/// Errors of a plan request.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[non_exhaustive]
pub enum PlanError {
    /// The ROI is empty or leaves the volume.
    #[error("roi {roi} does not fit the volume: {source}")]
    Roi {
        /// The ROI asked for.
        roi: Box3,
        /// Why.
        source: RoiError,
    },
    /// The target level is beyond the coarsest level.
    #[error("target level {target} is beyond the coarsest level {levels}")]
    Level {
        /// The level asked for.
        target: u32,
        /// Levels of the volume.
        levels: u32,
    },
    /// The context level is below the target or beyond the coarsest level.
    #[error("context level {context} must lie between the target level {target} and the coarsest level {levels}")]
    Context {
        /// The context level asked for.
        context: u32,
        /// The target level.
        target: u32,
        /// Levels of the volume.
        levels: u32,
    },
    /// The manifest itself is unusable.
    #[error("manifest is invalid: {0}")]
    Manifest(String),
}

/// The packets, in priority order, that reconstruct `roi` (level-0 voxels)
/// at level `target`, optionally with the whole volume at level `context`.
///
/// Order: the coarse packets intersecting the ROI (all of them when a
/// context is asked for; with the default levels the coarse band is one
/// packet anyway); then, with a context `C`, every detail brick of the
/// levels `L, L-1, ..., C+1`; then for each level `k` from `min(L, C)`
/// (or `L`) down to `target + 1` the detail bricks of level `k` that
/// intersect `roi.at_level(k)`. Inside a level bricks come in raster order.
/// No packet appears twice.
///
/// # Errors
/// [`PlanError`] for a bad ROI, target or context.
pub fn plan_keys(
    g: &Geometry,
    roi: &Box3,
    target: u32,
    context: Option<u32>,
) -> Result<Vec<PacketKey>, PlanError> {
    roi.check_within(g.dims)
        .map_err(|source| PlanError::Roi { roi: *roi, source })?;
    let levels = g.levels;
    if target > levels {
        return Err(PlanError::Level { target, levels });
    }
    if let Some(c) = context {
        if c < target || c > levels {
            return Err(PlanError::Context {
                context: c,
                target,
                levels,
            });
        }
    }
    let mut out = Vec::new();
    let full = g.dims.full_box();
    let coarse_region = if context.is_some() { full } else { *roi };
    out.extend(g.bricks_intersecting(PacketKind::Coarse, levels, &coarse_region.at_level(levels)));
    let mut top = levels;
    if let Some(c) = context {
        for k in ((c + 1)..=levels).rev() {
            out.extend(g.bricks_intersecting(PacketKind::Detail, k, &full.at_level(k)));
        }
        top = c;
    }
    for k in ((target + 1)..=top).rev() {
        out.extend(g.bricks_intersecting(PacketKind::Detail, k, &roi.at_level(k)));
    }
    Ok(out)
}

/// As [`plan_keys`], as indices into [`Manifest::packets`].
///
/// # Errors
/// As [`plan_keys`]; [`PlanError::Manifest`] when the manifest's geometry
/// is invalid or its index lacks a planned packet.
pub fn plan(
    manifest: &Manifest,
    roi: &Box3,
    target: u32,
    context: Option<u32>,
) -> Result<Vec<usize>, PlanError> {
    let g = manifest
        .geometry()
        .map_err(|e| PlanError::Manifest(e.to_string()))?;
    plan_keys(&g, roi, target, context)?
        .iter()
        .map(|k| {
            g.key_index(k)
                .filter(|&i| manifest.packets.get(i).map(|e| e.key()) == Some(*k))
                .ok_or_else(|| PlanError::Manifest(format!("the packet index lacks the {k}")))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use volstream_volume::Dims;

    #[test]
    fn plan_orders_coarse_to_fine_without_duplicates() {
        let g = Geometry::with_components(Dims::new(200, 100, 50), 1, Some(3), 8).unwrap();
        let roi = Box3::new([10, 20, 5], [90, 30, 20]);
        let keys = plan_keys(&g, &roi, 0, None).unwrap();
        assert_eq!(keys[0].kind, PacketKind::Coarse);
        let levels: Vec<u32> = keys.iter().skip(1).map(|k| k.level).collect();
        assert!(levels.windows(2).all(|w| w[0] >= w[1]));
        let mut sorted = keys.clone();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted.len(), keys.len());
        // Level 1 bricks: x 5..45 -> bricks 0..6, y 10..15 -> 1..2, z 2..10 -> 0..2.
        assert_eq!(keys.iter().filter(|k| k.level == 1).count(), 12);

        let ctx = plan_keys(&g, &roi, 0, Some(2)).unwrap();
        assert_eq!(
            ctx.iter()
                .filter(|k| k.level == 3 && k.kind == PacketKind::Detail)
                .count(),
            g.packets_in(PacketKind::Detail, 3)
        );
        assert!(matches!(
            plan_keys(&g, &roi, 2, Some(1)),
            Err(PlanError::Context { .. })
        ));
        assert!(matches!(
            plan_keys(&g, &roi, 4, None),
            Err(PlanError::Level { .. })
        ));
        assert!(matches!(
            plan_keys(&g, &Box3::new([0, 0, 0], [201, 1, 1]), 0, None),
            Err(PlanError::Roi { .. })
        ));
    }
}
