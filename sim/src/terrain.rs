//! Terrains of Sec. IV-B as unions of axis-aligned boxes.
//!
//! Boxes make height queries exact (the 187-point height scan reads the same surface that
//! rapier collides with, checked against ray casts in the tests) and cost nothing to build.

// `!(x > 0.0)` is deliberate throughout: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use rapier3d::prelude::*;

use crate::config::TerrainConfig;
use crate::SimError;

/// Height reported where no box lies under a point (outside the modelled floor).
pub const VOID_HEIGHT: f32 = -10.0;

/// An axis-aligned box: `min` and `max` corners in world coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TerrainBox {
    pub min: [f32; 3],
    pub max: [f32; 3],
}

impl TerrainBox {
    fn new(x: (f32, f32), y: (f32, f32), z: (f32, f32)) -> Self {
        Self {
            min: [x.0, y.0, z.0],
            max: [x.1, y.1, z.1],
        }
    }
    fn contains_xy(&self, x: f32, y: f32) -> bool {
        x >= self.min[0] && x <= self.max[0] && y >= self.min[1] && y <= self.max[1]
    }
}

#[derive(Debug, Clone)]
pub struct Terrain {
    pub boxes: Vec<TerrainBox>,
    /// Indices into `boxes` of IslandTraverse's footholds (empty on other terrains), so that
    /// an eval can count the steps taken on them.
    pub footholds: Vec<usize>,
}

/// Floor extent of the obstacle terrains: the robot starts at the origin facing +x.
const X_BACK: f32 = -4.0;
const X_FRONT: f32 = 6.0;
const Y_HALF: f32 = 3.0;
/// Thickness of slabs below their top surface.
const SLAB: f32 = 0.5;

impl Terrain {
    pub fn new(cfg: &TerrainConfig) -> Result<Self, SimError> {
        let bad = |field: &str, reason: &str| SimError::Invalid {
            file: "task".into(),
            field: format!("terrain.{field}"),
            reason: reason.into(),
        };
        let floor = |x0: f32, x1: f32| TerrainBox::new((x0, x1), (-Y_HALF, Y_HALF), (-SLAB, 0.0));
        let mut foothold_boxes = Vec::new();
        let boxes = match cfg {
            TerrainConfig::Flat { half_extent } => {
                if !(*half_extent > 0.5 && half_extent.is_finite()) {
                    return Err(bad("half_extent", "must be > 0.5 m"));
                }
                let h = *half_extent;
                vec![TerrainBox::new((-h, h), (-h, h), (-SLAB, 0.0))]
            }
            TerrainConfig::Hurdle {
                distance,
                height,
                thickness,
            } => {
                if !(*distance > 0.3 && *distance < X_FRONT - 1.0) {
                    return Err(bad("distance", "must be in (0.3, 5) m"));
                }
                if !(*height > 0.0 && *height < 3.0) {
                    return Err(bad("height", "must be in (0, 3) m"));
                }
                if !(*thickness > 0.0 && *thickness < 1.0) {
                    return Err(bad("thickness", "must be in (0, 1) m"));
                }
                let (d, t) = (*distance, *thickness);
                vec![
                    floor(X_BACK, X_FRONT),
                    TerrainBox::new(
                        (d - t / 2.0, d + t / 2.0),
                        (-Y_HALF, Y_HALF),
                        (0.0, *height),
                    ),
                ]
            }
            TerrainConfig::Ledge { distance, height } => {
                if !(*distance > 0.3 && *distance < X_FRONT - 1.0) {
                    return Err(bad("distance", "must be in (0.3, 5) m"));
                }
                if !(*height > 0.0 && *height < 3.0) {
                    return Err(bad("height", "must be in (0, 3) m"));
                }
                vec![
                    floor(X_BACK, X_FRONT),
                    TerrainBox::new((*distance, X_FRONT), (-Y_HALF, Y_HALF), (0.0, *height)),
                ]
            }
            TerrainConfig::Gap {
                start,
                width,
                depth,
            } => {
                Self::check_gap(*start, *width, *depth).map_err(|(f, r)| bad(f, r))?;
                Self::gap_boxes(*start, *width, *depth)
            }
            TerrainConfig::Islands {
                start,
                width,
                depth,
                foothold_size,
                footholds,
            } => {
                Self::check_gap(*start, *width, *depth).map_err(|(f, r)| bad(f, r))?;
                if !(*foothold_size > 0.0 && *foothold_size < *width) {
                    return Err(bad("foothold_size", "must be in (0, width) m"));
                }
                let mut b = Self::gap_boxes(*start, *width, *depth);
                for &x in footholds {
                    if !(x - foothold_size / 2.0 >= *start
                        && x + foothold_size / 2.0 <= start + width)
                    {
                        return Err(bad("footholds", "every foothold must lie inside the gap"));
                    }
                    let s = foothold_size / 2.0;
                    foothold_boxes.push(b.len());
                    b.push(TerrainBox::new((x - s, x + s), (-s, s), (-depth, 0.0)));
                }
                b
            }
        };
        Ok(Self {
            boxes,
            footholds: foothold_boxes,
        })
    }

    fn check_gap(start: f32, width: f32, depth: f32) -> Result<(), (&'static str, &'static str)> {
        if !(start > 0.3 && start < 3.0) {
            return Err(("start", "must be in (0.3, 3) m"));
        }
        if !(width > 0.0 && start + width < X_FRONT - 1.0) {
            return Err(("width", "must be positive and end before 5 m"));
        }
        if !(depth > 0.0 && depth < 5.0) {
            return Err(("depth", "must be in (0, 5) m"));
        }
        Ok(())
    }

    fn gap_boxes(start: f32, width: f32, depth: f32) -> Vec<TerrainBox> {
        vec![
            // Pit floor below the gap, so a robot that falls in lands (and terminates).
            TerrainBox::new(
                (X_BACK, X_FRONT),
                (-Y_HALF, Y_HALF),
                (-depth - SLAB, -depth),
            ),
            TerrainBox::new((X_BACK, start), (-Y_HALF, Y_HALF), (-SLAB, 0.0)),
            TerrainBox::new((start + width, X_FRONT), (-Y_HALF, Y_HALF), (-SLAB, 0.0)),
        ]
    }

    /// Exact height of the surface at (x, y): the highest box top over the point.
    pub fn height(&self, x: f32, y: f32) -> f32 {
        self.boxes
            .iter()
            .filter(|b| b.contains_xy(x, y))
            .map(|b| b.max[2])
            .fold(VOID_HEIGHT, f32::max)
    }

    /// Inserts the boxes as fixed colliders (no rigid body needed for static geometry).
    /// Adds every box as a fixed collider; returns their handles in box order.
    pub fn insert(
        &self,
        colliders: &mut ColliderSet,
        groups: InteractionGroups,
        friction: f32,
    ) -> Vec<ColliderHandle> {
        let mut handles = Vec::with_capacity(self.boxes.len());
        for b in &self.boxes {
            let half = Vector::new(
                (b.max[0] - b.min[0]) / 2.0,
                (b.max[1] - b.min[1]) / 2.0,
                (b.max[2] - b.min[2]) / 2.0,
            );
            let centre = Vector::new(
                (b.max[0] + b.min[0]) / 2.0,
                (b.max[1] + b.min[1]) / 2.0,
                (b.max[2] + b.min[2]) / 2.0,
            );
            handles.push(
                colliders.insert(
                    ColliderBuilder::cuboid(half.x, half.y, half.z)
                        .translation(centre)
                        .friction(friction)
                        .collision_groups(groups)
                        .build(),
                ),
            );
        }
        handles
    }
}
