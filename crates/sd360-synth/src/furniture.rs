//! Furniture and fittings built from boxes, cylinders and spheres, placed in the spaces of a floor
//! plan: against walls, free-standing, on walls, hanging from ceilings, some close to the rig.
//! Lamps, fixtures and windows also bring the scene's lights.

use crate::materials;
use crate::primitives::Shape;
use crate::rig::{Rig, RIG_CLEARANCE};
use crate::rng::{chance, int, log_uniform, uniform, weighted, SceneRng};
use crate::scene::{Light, Object};
use crate::shell::{Shell, SpaceKind};
use crate::textures::Material;
use glam::{DVec2, DVec3, Vec3};
use std::f64::consts::{FRAC_PI_2, PI};

/// More lights cost a shadow ray each per colour sample; four keeps a pair near a second.
pub const MAX_LIGHTS: usize = 4;
/// Objects per scene at most (bins stay short, scenes stay readable).
const MAX_OBJECTS: usize = 200;

/// A part in an item's own frame: x along its width, y toward its front (away from a wall), z up,
/// origin on the floor (or wall foot) at the middle of its footprint.
#[derive(Debug, Clone, Copy)]
enum Part {
    Box { c: DVec3, half: DVec3 },
    Cyl { base: DVec3, r: f64, h: f64 },
    Ball { c: DVec3, r: f64 },
}

struct Item {
    parts: Vec<(Part, u16)>,
    /// Lights in the item frame: (centre, extent of the sample points in x, y, z; intensity).
    lights: Vec<(DVec3, DVec3, Vec3)>,
}

impl Item {
    fn new() -> Self {
        Item {
            parts: Vec::new(),
            lights: Vec::new(),
        }
    }

    fn bx(&mut self, c: DVec3, half: DVec3, m: u16) {
        self.parts.push((Part::Box { c, half }, m));
    }

    fn cyl(&mut self, base: DVec3, r: f64, h: f64, m: u16) {
        self.parts.push((Part::Cyl { base, r, h }, m));
    }

    fn ball(&mut self, c: DVec3, r: f64, m: u16) {
        self.parts.push((Part::Ball { c, r }, m));
    }
}

fn v(x: f64, y: f64, z: f64) -> DVec3 {
    DVec3::new(x, y, z)
}

/// Places items into a floor plan, keeping clear of the rig and of each other's footprints.
pub struct Placer<'a> {
    rng: &'a mut SceneRng,
    shell: &'a Shell,
    rig: Rig,
    pub materials: &'a mut Vec<Material>,
    pub objects: Vec<Object>,
    pub lights: Vec<Light>,
    floor_plan: Vec<(DVec2, DVec2)>,
}

impl<'a> Placer<'a> {
    pub fn new(
        rng: &'a mut SceneRng,
        shell: &'a Shell,
        rig: Rig,
        materials: &'a mut Vec<Material>,
    ) -> Self {
        Placer {
            rng,
            shell,
            rig,
            materials,
            objects: Vec::new(),
            lights: Vec::new(),
            floor_plan: Vec::new(),
        }
    }

    fn mat(&mut self, m: Material) -> u16 {
        self.materials.push(m);
        (self.materials.len() - 1) as u16
    }

    fn furniture_mat(&mut self, solid: bool) -> u16 {
        let m = materials::furniture(self.rng, solid);
        self.mat(m)
    }

    /// World shapes of an item placed at `origin` turned by `yaw`.
    fn shapes(item: &Item, origin: DVec3, yaw: f64) -> Vec<(Shape, u16)> {
        let (c, s) = (yaw.cos(), yaw.sin());
        let rot = |p: DVec3| origin + DVec3::new(c * p.x - s * p.y, s * p.x + c * p.y, p.z);
        item.parts
            .iter()
            .map(|&(p, m)| {
                let shape = match p {
                    Part::Box { c: bc, half } => Shape::cuboid(rot(bc), half, yaw),
                    Part::Cyl { base, r, h } => Shape::Cylinder {
                        base: rot(base),
                        radius: r,
                        height: h,
                    },
                    Part::Ball { c: bc, r } => Shape::Sphere {
                        centre: rot(bc),
                        radius: r,
                    },
                };
                (shape, m)
            })
            .collect()
    }

    /// Adds an item if it keeps clear of the rig, stays in free space and (when `claims_floor`)
    /// does not overlap what already stands there.
    fn commit(&mut self, item: &Item, origin: DVec3, yaw: f64, claims_floor: bool) -> bool {
        if item.parts.is_empty() || self.objects.len() + item.parts.len() > MAX_OBJECTS {
            return false;
        }
        let shapes = Self::shapes(item, origin, yaw);
        if !shapes
            .iter()
            .all(|(s, _)| self.rig.clear_of(s, RIG_CLEARANCE))
        {
            return false;
        }
        let (mut lo, mut hi) = (DVec2::splat(f64::MAX), DVec2::splat(f64::MIN));
        for (s, _) in &shapes {
            let (a, b) = s.footprint();
            lo = lo.min(a);
            hi = hi.max(b);
        }
        if claims_floor {
            let shrink = DVec2::splat(0.01);
            if self
                .floor_plan
                .iter()
                .any(|(a, b)| (lo + shrink).cmplt(*b).all() && a.cmplt(hi - shrink).all())
            {
                return false;
            }
        }
        // Every part's bounding sphere centre must be in free space (nothing sticks out of the room
        // into a neighbouring one, where it would float).
        if !shapes
            .iter()
            .all(|(s, _)| self.shell.contains(s.bounding_sphere().0, -1e-6))
        {
            return false;
        }
        if claims_floor {
            self.floor_plan.push((lo, hi));
        }
        for (shape, material) in shapes {
            self.objects.push(Object {
                shape,
                material,
                mesh: None,
            });
        }
        let (c, s) = (yaw.cos(), yaw.sin());
        for &(centre, extent, intensity) in &item.lights {
            if self.lights.len() >= MAX_LIGHTS {
                break;
            }
            let rot = |p: DVec3| DVec3::new(c * p.x - s * p.y, s * p.x + c * p.y, p.z);
            let points = [(-1.0, -1.0), (1.0, 1.0), (1.0, -1.0), (-1.0, 1.0)].map(|(a, b)| {
                // Sample points on the light's extent; vertical lights spread in x and z.
                let off = if extent.z > 0.0 {
                    v(a * extent.x, 0.0, b * extent.z)
                } else {
                    v(a * extent.x, b * extent.y, 0.0)
                } * 0.5;
                origin + rot(centre + off)
            });
            self.lights.push(Light {
                points,
                intensity,
                far: false,
            });
        }
        true
    }

    fn light_colour(&mut self) -> Vec3 {
        // From warm incandescent to cool daylight, normalised to unit luminance-ish.
        let t = uniform(self.rng, 0.0, 1.0) as f32;
        let warm = Vec3::new(1.0, 0.75, 0.5);
        let cool = Vec3::new(0.8, 0.9, 1.0);
        let c = warm + (cool - warm) * t;
        c / (0.2126 * c.x + 0.7152 * c.y + 0.0722 * c.z)
    }

    /// Furnishes the whole shell.
    pub fn furnish(&mut self) {
        let spaces: Vec<usize> = (0..self.shell.spaces.len())
            .filter(|&i| self.shell.spaces[i].kind != SpaceKind::Passage)
            .collect();
        // Lights first, so every space is lit before the cap runs out.
        for &i in &spaces {
            let s = &self.shell.spaces[i];
            let area = s.size().x * s.size().y;
            let wanted = if s.kind == SpaceKind::Room {
                1 + (area > 20.0 && chance(self.rng, 0.5)) as usize
            } else {
                1
            };
            for _ in 0..wanted {
                for _ in 0..10 {
                    if self.ceiling_light(i) {
                        break;
                    }
                }
            }
        }
        for &i in &spaces {
            let s = &self.shell.spaces[i];
            let area = s.size().x * s.size().y;
            let (lo, hi) = if s.kind == SpaceKind::Room {
                (0.3, 1.0)
            } else {
                (0.1, 0.4)
            };
            let n = ((area * uniform(self.rng, lo, hi)) as usize).clamp(2, 24);
            for _ in 0..n {
                for _ in 0..6 {
                    if self.random_item(i) {
                        break;
                    }
                }
            }
        }
        if chance(self.rng, 0.7) {
            let n = int(self.rng, 1, 3);
            for _ in 0..n {
                for _ in 0..20 {
                    if self.near_rig_item() {
                        break;
                    }
                }
            }
        }
    }

    fn random_item(&mut self, space: usize) -> bool {
        match weighted(
            self.rng,
            &[
                1.2, 0.8, 1.0, 0.8, 0.5, 0.4, 0.8, 0.3, 0.4, 0.3, 0.5, 0.4, 1.2, 0.5, 0.3, 0.4,
                0.5, 0.3, 0.4, 0.5,
            ],
        ) {
            0 => self.against_wall(space, WallKind::Cabinet),
            1 => self.against_wall(space, WallKind::Shelf),
            2 => self.free_standing(space, FreeKind::Table),
            3 => self.free_standing(space, FreeKind::Chair),
            4 => self.against_wall(space, WallKind::Sofa),
            5 => self.against_wall(space, WallKind::Bed),
            6 => self.free_standing(space, FreeKind::Crates),
            7 => self.free_standing(space, FreeKind::Column),
            8 => self.free_standing(space, FreeKind::Pole),
            9 => self.free_standing(space, FreeKind::FloorLamp),
            10 => self.free_standing(space, FreeKind::Ball),
            11 => self.free_standing(space, FreeKind::Plant),
            12 => self.on_wall(space, MountKind::Poster),
            13 => self.on_wall(space, MountKind::Window),
            14 => self.on_wall(space, MountKind::Whiteboard),
            15 => self.on_wall(space, MountKind::Door),
            16 => self.on_wall(space, MountKind::Shelf),
            17 => self.beam(space),
            18 => self.pendant(space, None),
            _ => self.rug(space),
        }
    }

    /// A random point of a space's floor, at least `margin` from its walls.
    fn floor_point(&mut self, space: usize, margin: f64) -> Option<DVec3> {
        let s = &self.shell.spaces[space];
        if s.size().x < 2.0 * margin || s.size().y < 2.0 * margin {
            return None;
        }
        Some(v(
            uniform(self.rng, s.min.x + margin, s.max.x - margin),
            uniform(self.rng, s.min.y + margin, s.max.y - margin),
            s.min.z,
        ))
    }

    /// Whether the wall of `space` on `side` is solid over `[lo, hi]` along it, `[z0, z1]` up it.
    fn wall_is_solid(&self, space: usize, side: usize, lo: f64, hi: f64, z0: f64, z1: f64) -> bool {
        let s = &self.shell.spaces[space];
        let (axis, dir) = (side / 2, if side % 2 == 1 { 1.0 } else { -1.0 });
        let wall = if dir > 0.0 { s.max[axis] } else { s.min[axis] };
        let steps = (((hi - lo) / 0.25).ceil() as usize).max(1);
        (0..=steps).all(|i| {
            (0..=2).all(|k| {
                let mut p = DVec3::ZERO;
                p[1 - axis] = lo + (hi - lo) * i as f64 / steps as f64;
                p[axis] = wall + dir * 0.03;
                p.z = z0 + (z1 - z0) * k as f64 / 2.0;
                !self.shell.contains(p, 0.0)
            })
        })
    }

    /// A spot on a wall for an item `width` wide and `z0..z1` high: the item-frame origin on the
    /// wall foot and the yaw that turns the item's front (+y) into the room.
    fn wall_spot(&mut self, space: usize, width: f64, z0: f64, z1: f64) -> Option<(DVec3, f64)> {
        let s = self.shell.spaces[space].clone();
        let side = int(self.rng, 0, 3);
        let (axis, dir) = (side / 2, if side % 2 == 1 { 1.0 } else { -1.0 });
        let along = 1 - axis;
        let span = s.size()[along];
        if span < width + 0.1 || z1 > s.max.z - 0.02 {
            return None;
        }
        let a = uniform(
            self.rng,
            s.min[along] + width / 2.0 + 0.05,
            s.max[along] - width / 2.0 - 0.05,
        );
        if !self.wall_is_solid(
            space,
            side,
            a - width / 2.0,
            a + width / 2.0,
            s.min.z + z0,
            s.min.z + z1,
        ) {
            return None;
        }
        let mut origin = DVec3::new(0.0, 0.0, s.min.z);
        origin[along] = a;
        origin[axis] = if dir > 0.0 { s.max[axis] } else { s.min[axis] };
        // Item +y = (−sin yaw, cos yaw) must point into the room, i.e. along −dir on `axis`.
        let yaw = if axis == 0 {
            dir * FRAC_PI_2
        } else if dir > 0.0 {
            PI
        } else {
            0.0
        };
        Some((origin, yaw))
    }

    fn against_wall(&mut self, space: usize, kind: WallKind) -> bool {
        let mut item = Item::new();
        let (width, depth, height);
        match kind {
            WallKind::Cabinet => {
                width = uniform(self.rng, 0.4, 2.5);
                depth = uniform(self.rng, 0.3, 0.8);
                height = uniform(self.rng, 0.4, 2.2);
                let body = self.furniture_mat(false);
                item.bx(
                    v(0.0, depth / 2.0, height / 2.0),
                    v(width, depth, height) / 2.0,
                    body,
                );
                if chance(self.rng, 0.5) && height < 1.3 {
                    let top = self.furniture_mat(false);
                    let t = uniform(self.rng, 0.02, 0.05);
                    let o = uniform(self.rng, 0.0, 0.04);
                    item.bx(
                        v(0.0, depth / 2.0 + o / 2.0, height + t / 2.0),
                        v(width / 2.0 + o, depth / 2.0 + o / 2.0, t / 2.0),
                        top,
                    );
                    self.add_small_things(&mut item, width, depth, height + t, depth / 2.0);
                }
            }
            WallKind::Shelf => {
                width = uniform(self.rng, 0.5, 2.0);
                depth = uniform(self.rng, 0.25, 0.45);
                height = uniform(self.rng, 0.8, 2.2);
                let frame = self.furniture_mat(false);
                let t = uniform(self.rng, 0.015, 0.04);
                for x in [-width / 2.0 + t / 2.0, width / 2.0 - t / 2.0] {
                    item.bx(
                        v(x, depth / 2.0, height / 2.0),
                        v(t, depth, height) / 2.0,
                        frame,
                    );
                }
                if chance(self.rng, 0.6) {
                    item.bx(
                        v(0.0, t / 2.0, height / 2.0),
                        v(width, t, height) / 2.0,
                        frame,
                    );
                }
                let boards = int(self.rng, 2, 5);
                let book_mats: Vec<u16> = (0..int(self.rng, 2, 5))
                    .map(|_| {
                        if chance(self.rng, 0.4) {
                            let m = materials::text(self.rng);
                            self.mat(m)
                        } else {
                            self.furniture_mat(false)
                        }
                    })
                    .collect();
                let gap = height / boards as f64;
                for b in 0..=boards {
                    let z = (b as f64 * gap).clamp(t / 2.0, height - t / 2.0);
                    item.bx(
                        v(0.0, depth / 2.0, z),
                        v(width - 2.0 * t, depth, t) / 2.0,
                        frame,
                    );
                    if b < boards && chance(self.rng, 0.8) {
                        let mut x = -width / 2.0 + t + uniform(self.rng, 0.0, 0.1);
                        while x < width / 2.0 - t - 0.08 {
                            let bw = uniform(self.rng, 0.02, 0.07);
                            let bh = uniform(self.rng, 0.4, 0.9) * (gap - t);
                            let bd = depth * uniform(self.rng, 0.6, 0.9);
                            let m = book_mats[int(self.rng, 0, book_mats.len() - 1)];
                            item.bx(
                                v(x + bw / 2.0, bd / 2.0 + 0.02, z + t / 2.0 + bh / 2.0),
                                v(bw, bd, bh) / 2.0,
                                m,
                            );
                            x += bw
                                + if chance(self.rng, 0.15) {
                                    uniform(self.rng, 0.05, 0.3)
                                } else {
                                    0.002
                                };
                        }
                    }
                }
            }
            WallKind::Sofa => {
                width = uniform(self.rng, 1.3, 2.6);
                depth = uniform(self.rng, 0.8, 1.0);
                height = uniform(self.rng, 0.7, 0.95);
                let fabric = {
                    let m = materials::furniture(self.rng, false);
                    self.mat(m)
                };
                let seat = uniform(self.rng, 0.38, 0.48);
                let arm = uniform(self.rng, 0.1, 0.25);
                item.bx(
                    v(0.0, depth / 2.0, seat / 2.0),
                    v(width, depth, seat) / 2.0,
                    fabric,
                );
                item.bx(
                    v(0.0, 0.12, height / 2.0),
                    v(width, 0.24, height) / 2.0,
                    fabric,
                );
                for x in [-width / 2.0 + arm / 2.0, width / 2.0 - arm / 2.0] {
                    item.bx(
                        v(x, depth / 2.0, (seat + 0.2) / 2.0),
                        v(arm, depth, seat + 0.2) / 2.0,
                        fabric,
                    );
                }
                let cushions = self.furniture_mat(false);
                let n = int(self.rng, 0, 3);
                for k in 0..n {
                    let x = -width / 2.0 + arm + 0.25 + k as f64 * 0.45;
                    if x < width / 2.0 - arm - 0.2 {
                        item.bx(v(x, 0.33, seat + 0.18), v(0.4, 0.14, 0.36) / 2.0, cushions);
                    }
                }
            }
            WallKind::Bed => {
                width = uniform(self.rng, 0.9, 2.0);
                depth = uniform(self.rng, 1.9, 2.2);
                height = uniform(self.rng, 0.8, 1.3);
                let frame = self.furniture_mat(false);
                let sheet = {
                    let m = materials::furniture(self.rng, false);
                    self.mat(m)
                };
                let base = uniform(self.rng, 0.25, 0.4);
                let mattress = uniform(self.rng, 0.15, 0.25);
                item.bx(
                    v(0.0, depth / 2.0, base / 2.0),
                    v(width, depth, base) / 2.0,
                    frame,
                );
                item.bx(
                    v(0.0, depth / 2.0 + 0.02, base + mattress / 2.0),
                    v(width - 0.04, depth - 0.08, mattress) / 2.0,
                    sheet,
                );
                item.bx(
                    v(0.0, 0.03, height / 2.0),
                    v(width + 0.04, 0.06, height) / 2.0,
                    frame,
                );
                let pillow = self.furniture_mat(false);
                item.bx(
                    v(0.0, 0.3, base + mattress + 0.06),
                    v(width * 0.8, 0.35, 0.12) / 2.0,
                    pillow,
                );
            }
        }
        let Some((origin, yaw)) = self.wall_spot(space, width, 0.0, height) else {
            return false;
        };
        // A few millimetres off the wall, as real furniture stands.
        let (c, s) = (yaw.cos(), yaw.sin());
        let off = DVec3::new(-s, c, 0.0) * 0.005;
        self.commit(&item, origin + off, yaw, true)
    }

    /// Cups, vases, books and balls on a surface at height `z` spanning `w` x `d` around (0, y0).
    fn add_small_things(&mut self, item: &mut Item, w: f64, d: f64, z: f64, y0: f64) {
        let n = int(self.rng, 0, 4);
        for _ in 0..n {
            let x = uniform(self.rng, -w / 2.0 + 0.08, w / 2.0 - 0.08);
            let y = y0 + uniform(self.rng, -d / 2.0 + 0.08, d / 2.0 - 0.08);
            let m = self.furniture_mat(true);
            match int(self.rng, 0, 2) {
                0 => {
                    let r = uniform(self.rng, 0.03, 0.08);
                    item.cyl(v(x, y, z), r, uniform(self.rng, 0.06, 0.35), m)
                }
                1 => {
                    let s = v(
                        uniform(self.rng, 0.08, 0.35),
                        uniform(self.rng, 0.08, 0.3),
                        uniform(self.rng, 0.02, 0.25),
                    );
                    item.bx(v(x, y, z + s.z / 2.0), s / 2.0, m)
                }
                _ => {
                    let r = uniform(self.rng, 0.04, 0.12);
                    item.ball(v(x, y, z + r), r, m)
                }
            }
        }
    }

    fn build_free(&mut self, kind: FreeKind, ceiling: f64) -> Item {
        let mut item = Item::new();
        match kind {
            FreeKind::Table => {
                let w = uniform(self.rng, 0.5, 2.4);
                let d = uniform(self.rng, 0.5, 1.2).min(w * 1.2);
                let h = uniform(self.rng, 0.45, 1.1);
                let t = uniform(self.rng, 0.02, 0.06);
                let top = self.furniture_mat(false);
                let legs = if chance(self.rng, 0.5) {
                    top
                } else {
                    self.furniture_mat(false)
                };
                item.bx(v(0.0, 0.0, h - t / 2.0), v(w, d, t) / 2.0, top);
                match int(self.rng, 0, 2) {
                    0 => {
                        let r = uniform(self.rng, 0.015, 0.04);
                        for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
                            item.cyl(
                                v(sx * (w / 2.0 - 0.06), sy * (d / 2.0 - 0.06), 0.0),
                                r,
                                h - t,
                                legs,
                            );
                        }
                    }
                    1 => {
                        let s = uniform(self.rng, 0.03, 0.08);
                        for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
                            item.bx(
                                v(sx * (w / 2.0 - s), sy * (d / 2.0 - s), (h - t) / 2.0),
                                v(s, s, h - t) / 2.0,
                                legs,
                            );
                        }
                    }
                    _ => {
                        item.cyl(v(0.0, 0.0, 0.0), uniform(self.rng, 0.04, 0.1), h - t, legs);
                        item.cyl(
                            v(0.0, 0.0, 0.0),
                            (w.min(d) / 2.0 * 0.7).max(0.15),
                            0.03,
                            legs,
                        );
                    }
                }
                self.add_small_things(&mut item, w, d, h, 0.0);
            }
            FreeKind::Chair => {
                let s = uniform(self.rng, 0.38, 0.5);
                let h = uniform(self.rng, 0.42, 0.5);
                let m = self.furniture_mat(false);
                let seat = if chance(self.rng, 0.5) {
                    m
                } else {
                    self.furniture_mat(false)
                };
                item.bx(v(0.0, 0.0, h - 0.02), v(s, s, 0.04) / 2.0, seat);
                let back = uniform(self.rng, 0.35, 0.5);
                item.bx(
                    v(0.0, -s / 2.0 + 0.015, h + back / 2.0),
                    v(s, 0.03, back) / 2.0,
                    m,
                );
                for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
                    item.bx(
                        v(
                            sx * (s / 2.0 - 0.02),
                            sy * (s / 2.0 - 0.02),
                            (h - 0.04) / 2.0,
                        ),
                        v(0.03, 0.03, h - 0.04) / 2.0,
                        m,
                    );
                }
            }
            FreeKind::Crates => {
                let mut z = 0.0;
                let n = if chance(self.rng, 0.3) {
                    int(self.rng, 2, 3)
                } else {
                    1
                };
                let mut size = uniform(self.rng, 0.25, 1.0);
                for _ in 0..n {
                    let m = self.furniture_mat(false);
                    let s = v(
                        size * uniform(self.rng, 0.7, 1.3),
                        size * uniform(self.rng, 0.7, 1.3),
                        size * uniform(self.rng, 0.5, 1.0),
                    );
                    item.bx(v(0.0, 0.0, z + s.z / 2.0), s / 2.0, m);
                    z += s.z;
                    size *= uniform(self.rng, 0.5, 0.9);
                }
            }
            FreeKind::Column => {
                let m = self.furniture_mat(true);
                if chance(self.rng, 0.6) {
                    item.cyl(DVec3::ZERO, uniform(self.rng, 0.1, 0.35), ceiling, m);
                } else {
                    let s = uniform(self.rng, 0.2, 0.6);
                    item.bx(v(0.0, 0.0, ceiling / 2.0), v(s, s, ceiling) / 2.0, m);
                }
            }
            FreeKind::Pole => {
                let m = self.furniture_mat(true);
                let h = if chance(self.rng, 0.6) {
                    ceiling
                } else {
                    uniform(self.rng, 0.8, ceiling * 0.8)
                };
                item.cyl(DVec3::ZERO, uniform(self.rng, 0.008, 0.04), h, m);
            }
            FreeKind::FloorLamp => {
                let metal = self.furniture_mat(true);
                let shade = {
                    let m = materials::lamp(self.rng);
                    self.mat(m)
                };
                let h = uniform(self.rng, 1.2, 1.7).min(ceiling - 0.4);
                let r = uniform(self.rng, 0.12, 0.25);
                let sh = uniform(self.rng, 0.18, 0.35);
                item.cyl(DVec3::ZERO, uniform(self.rng, 0.1, 0.18), 0.03, metal);
                item.cyl(DVec3::ZERO, uniform(self.rng, 0.008, 0.018), h, metal);
                item.cyl(v(0.0, 0.0, h), r, sh, shade);
                let colour = self.light_colour() * uniform(self.rng, 0.3, 1.0) as f32;
                item.lights
                    .push((v(0.0, 0.0, h + sh / 2.0), v(r, r, 0.0), colour));
            }
            FreeKind::Ball => {
                let r = log_uniform(self.rng, 0.08, 0.45);
                let m = self.furniture_mat(true);
                item.ball(v(0.0, 0.0, r), r, m);
            }
            FreeKind::Plant => {
                let pot = self.furniture_mat(true);
                let r = uniform(self.rng, 0.1, 0.25);
                let h = uniform(self.rng, 0.2, 0.5);
                item.cyl(DVec3::ZERO, r, h, pot);
                let leaves = {
                    let m = materials::foliage(self.rng);
                    self.mat(m)
                };
                let fr = r * uniform(self.rng, 1.2, 2.5);
                item.ball(v(0.0, 0.0, h + fr * 0.8), fr, leaves);
                if chance(self.rng, 0.5) {
                    item.ball(v(fr * 0.4, fr * 0.2, h + fr * 1.5), fr * 0.6, leaves);
                }
            }
        }
        item
    }

    fn free_standing(&mut self, space: usize, kind: FreeKind) -> bool {
        let ceiling = self.shell.spaces[space].size().z;
        let item = self.build_free(kind, ceiling);
        let radius = item_radius(&item);
        let Some(p) = self.floor_point(space, radius + 0.02) else {
            return false;
        };
        let yaw = if chance(self.rng, 0.4) {
            uniform(self.rng, -PI, PI)
        } else {
            int(self.rng, 0, 3) as f64 * FRAC_PI_2
        };
        self.commit(&item, p, yaw, true)
    }

    /// Something close to the cameras: the nearest surfaces a real rig sees (a table beside it, a
    /// pole, a chair), which is where disparities are largest.
    fn near_rig_item(&mut self) -> bool {
        let kind = [
            FreeKind::Table,
            FreeKind::Chair,
            FreeKind::Crates,
            FreeKind::Pole,
            FreeKind::Ball,
            FreeKind::Plant,
            FreeKind::FloorLamp,
        ][int(self.rng, 0, 6)];
        let space = self
            .shell
            .spaces
            .iter()
            .position(|s| s.kind == SpaceKind::Room && s.contains(self.rig.bottom, 0.0))
            .unwrap_or(0);
        let s = self.shell.spaces[space].clone();
        let item = self.build_free(kind, s.size().z);
        let radius = item_radius(&item);
        let a = uniform(self.rng, -PI, PI);
        let dist = radius + uniform(self.rng, 0.25, 1.0);
        let p = v(
            self.rig.bottom.x + dist * a.cos(),
            self.rig.bottom.y + dist * a.sin(),
            s.min.z,
        );
        let m = radius + 0.02;
        if p.x < s.min.x + m || p.x > s.max.x - m || p.y < s.min.y + m || p.y > s.max.y - m {
            return false;
        }
        let yaw = uniform(self.rng, -PI, PI);
        self.commit(&item, p, yaw, true)
    }

    fn on_wall(&mut self, space: usize, kind: MountKind) -> bool {
        let mut item = Item::new();
        let ceiling = self.shell.spaces[space].size().z;
        let (width, z0, z1);
        match kind {
            MountKind::Poster => {
                width = uniform(self.rng, 0.25, 1.6);
                let h = uniform(self.rng, 0.25, 1.2).min(width * 2.0);
                let t = uniform(self.rng, 0.003, 0.04);
                z0 = uniform(self.rng, 0.9, 1.9).min(ceiling - h - 0.1);
                z1 = z0 + h;
                let m = if chance(self.rng, 0.25) {
                    materials::text(self.rng)
                } else {
                    materials::poster(self.rng, DVec2::new(width, h))
                };
                let face = self.mat(m);
                if chance(self.rng, 0.5) {
                    let frame = self.furniture_mat(false);
                    let f = uniform(self.rng, 0.015, 0.05);
                    item.bx(
                        v(0.0, t / 2.0, z0 + h / 2.0),
                        v(width + 2.0 * f, t, h + 2.0 * f) / 2.0,
                        frame,
                    );
                    item.bx(
                        v(0.0, t + 0.001, z0 + h / 2.0),
                        v(width, 0.002, h) / 2.0,
                        face,
                    );
                } else {
                    item.bx(v(0.0, t / 2.0, z0 + h / 2.0), v(width, t, h) / 2.0, face);
                }
            }
            MountKind::Whiteboard => {
                width = uniform(self.rng, 0.8, 2.4);
                let h = uniform(self.rng, 0.6, 1.2);
                z0 = uniform(self.rng, 0.8, 1.1).min(ceiling - h - 0.1);
                z1 = z0 + h;
                let m = materials::text(self.rng);
                let face = self.mat(m);
                item.bx(v(0.0, 0.01, z0 + h / 2.0), v(width, 0.02, h) / 2.0, face);
            }
            MountKind::Window => {
                width = uniform(self.rng, 0.6, 2.5);
                let h = uniform(self.rng, 0.8, 1.8).min(ceiling - 0.9);
                z0 = uniform(self.rng, 0.6, 1.0).min(ceiling - h - 0.1);
                z1 = z0 + h;
                let m = materials::window(self.rng);
                let glass = self.mat(m);
                let frame = self.furniture_mat(false);
                item.bx(v(0.0, 0.005, z0 + h / 2.0), v(width, 0.01, h) / 2.0, glass);
                let f = uniform(self.rng, 0.03, 0.08);
                let depth = uniform(self.rng, 0.03, 0.12);
                for x in [-width / 2.0 - f / 2.0, width / 2.0 + f / 2.0] {
                    item.bx(
                        v(x, depth / 2.0, z0 + h / 2.0),
                        v(f, depth, h + 2.0 * f) / 2.0,
                        frame,
                    );
                }
                for z in [z0 - f / 2.0, z1 + f / 2.0] {
                    item.bx(v(0.0, depth / 2.0, z), v(width, depth, f) / 2.0, frame);
                }
                if chance(self.rng, 0.6) {
                    let mullions = int(self.rng, 1, 3);
                    for k in 1..=mullions {
                        let x = -width / 2.0 + width * k as f64 / (mullions + 1) as f64;
                        item.bx(
                            v(x, depth / 4.0, z0 + h / 2.0),
                            v(f * 0.6, depth / 2.0, h) / 2.0,
                            frame,
                        );
                    }
                }
                // Daylight: an area light just inside the window.
                let colour =
                    self.light_colour() * uniform(self.rng, 1.0, 3.0) as f32 * (width * h) as f32;
                item.lights.push((
                    v(0.0, 0.3, z0 + h / 2.0),
                    v(width * 0.8, 0.0, h * 0.8),
                    colour,
                ));
            }
            MountKind::Door => {
                width = uniform(self.rng, 0.75, 1.0);
                z0 = 0.0;
                z1 = uniform(self.rng, 1.95, 2.15).min(ceiling - 0.1);
                let m = self.furniture_mat(false);
                let t = uniform(self.rng, 0.02, 0.05);
                item.bx(v(0.0, t / 2.0, z1 / 2.0), v(width, t, z1) / 2.0, m);
                let knob = self.furniture_mat(true);
                item.ball(v(width / 2.0 - 0.08, t + 0.03, 1.0), 0.03, knob);
                let trim = self.furniture_mat(false);
                for x in [-width / 2.0 - 0.03, width / 2.0 + 0.03] {
                    item.bx(v(x, 0.01, z1 / 2.0), v(0.06, 0.02, z1) / 2.0, trim);
                }
            }
            MountKind::Shelf => {
                width = uniform(self.rng, 0.5, 1.6);
                let d = uniform(self.rng, 0.15, 0.35);
                let z = uniform(self.rng, 1.0, 2.0).min(ceiling - 0.5);
                let t = uniform(self.rng, 0.015, 0.04);
                z0 = z - t;
                z1 = z + 0.35;
                let m = self.furniture_mat(false);
                item.bx(v(0.0, d / 2.0, z - t / 2.0), v(width, d, t) / 2.0, m);
                self.add_small_things(&mut item, width, d, z, d / 2.0);
            }
        }
        let Some((origin, yaw)) = self.wall_spot(space, width + 0.2, z0, z1) else {
            return false;
        };
        self.commit(&item, origin, yaw, false)
    }

    fn ceiling_light(&mut self, space: usize) -> bool {
        if self.shell.spaces[space].open_top {
            return false; // nothing hangs from the sky
        }
        if chance(self.rng, 0.35) {
            return self.pendant(space, Some(true));
        }
        let s = self.shell.spaces[space].clone();
        let Some(p) = self.floor_point(space, 0.4) else {
            return false;
        };
        let mut item = Item::new();
        let shade = {
            let m = materials::lamp(self.rng);
            self.mat(m)
        };
        let h = s.size().z;
        let (ex, ey);
        if chance(self.rng, 0.5) {
            let r = uniform(self.rng, 0.1, 0.35);
            item.cyl(v(0.0, 0.0, h - 0.04), r, 0.04, shade);
            (ex, ey) = (r, r);
        } else {
            let a = uniform(self.rng, 0.2, 1.2);
            let b = uniform(self.rng, 0.1, 0.6);
            item.bx(v(0.0, 0.0, h - 0.025), v(a, b, 0.05) / 2.0, shade);
            (ex, ey) = (a, b);
        }
        let colour = self.light_colour() * (uniform(self.rng, 0.6, 1.6) * h * h) as f32;
        item.lights
            .push((v(0.0, 0.0, h - 0.08), v(ex, ey, 0.0), colour));
        let yaw = int(self.rng, 0, 1) as f64 * FRAC_PI_2;
        self.commit(&item, p, yaw, false)
    }

    /// A lamp hanging on a cord; `lit` forces it to bring a light (the space's main light).
    fn pendant(&mut self, space: usize, lit: Option<bool>) -> bool {
        if self.shell.spaces[space].open_top {
            return false; // nothing hangs from the sky
        }
        let s = self.shell.spaces[space].clone();
        let Some(p) = self.floor_point(space, 0.5) else {
            return false;
        };
        let h = s.size().z;
        let drop = uniform(self.rng, 0.3, (h - 1.9).max(0.35));
        let mut item = Item::new();
        let cord = self.furniture_mat(true);
        let z = h - drop;
        item.cyl(v(0.0, 0.0, z), 0.006, drop, cord);
        let shade = if chance(self.rng, 0.5) {
            let m = materials::lamp(self.rng);
            self.mat(m)
        } else {
            self.furniture_mat(true)
        };
        let r = uniform(self.rng, 0.1, 0.3);
        if chance(self.rng, 0.5) {
            item.ball(v(0.0, 0.0, z - r), r, shade);
        } else {
            item.cyl(v(0.0, 0.0, z - r), r, r, shade);
        }
        if lit.unwrap_or(chance(self.rng, 0.5)) {
            let colour = self.light_colour() * (uniform(self.rng, 0.6, 1.6) * h * h) as f32;
            item.lights
                .push((v(0.0, 0.0, z - r - 0.05), v(r, r, 0.0), colour));
        }
        self.commit(&item, p, 0.0, false)
    }

    fn beam(&mut self, space: usize) -> bool {
        if self.shell.spaces[space].open_top {
            return false; // nothing hangs from the sky
        }
        let s = self.shell.spaces[space].clone();
        let along_x = chance(self.rng, 0.5);
        let size = s.size();
        let w = uniform(self.rng, 0.1, 0.4);
        let d = uniform(self.rng, 0.1, 0.35);
        let m = self.furniture_mat(false);
        let mut item = Item::new();
        let (len, yaw) = if along_x {
            (size.x, 0.0)
        } else {
            (size.y, FRAC_PI_2)
        };
        item.bx(v(0.0, 0.0, size.z - d / 2.0), v(len - 0.002, w, d) / 2.0, m);
        let mut p = (s.min + s.max) * 0.5;
        p.z = s.min.z;
        if along_x {
            p.y = uniform(self.rng, s.min.y + w, s.max.y - w);
        } else {
            p.x = uniform(self.rng, s.min.x + w, s.max.x - w);
        }
        self.commit(&item, p, yaw, false)
    }

    fn rug(&mut self, space: usize) -> bool {
        let w = uniform(self.rng, 0.8, 3.0);
        let d = uniform(self.rng, 0.6, 2.5);
        let t = uniform(self.rng, 0.004, 0.02);
        let m = if chance(self.rng, 0.4) {
            materials::poster(self.rng, DVec2::new(w, d))
        } else {
            materials::furniture(self.rng, false)
        };
        let m = self.mat(m);
        let mut item = Item::new();
        item.bx(v(0.0, 0.0, t / 2.0), v(w, d, t) / 2.0, m);
        let Some(p) = self.floor_point(space, w.max(d) / 2.0 + 0.05) else {
            return false;
        };
        let yaw = if chance(self.rng, 0.7) {
            0.0
        } else {
            uniform(self.rng, -PI, PI)
        };
        self.commit(&item, p, yaw, false)
    }
}

#[derive(Clone, Copy)]
enum WallKind {
    Cabinet,
    Shelf,
    Sofa,
    Bed,
}

#[derive(Clone, Copy)]
enum FreeKind {
    Table,
    Chair,
    Crates,
    Column,
    Pole,
    FloorLamp,
    Ball,
    Plant,
}

#[derive(Clone, Copy)]
enum MountKind {
    Poster,
    Whiteboard,
    Window,
    Door,
    Shelf,
}

/// Radius of an item's footprint around its origin.
fn item_radius(item: &Item) -> f64 {
    item.parts
        .iter()
        .map(|(p, _)| match *p {
            Part::Box { c, half } => c.truncate().length() + half.truncate().length(),
            Part::Cyl { base, r, .. } => base.truncate().length() + r,
            Part::Ball { c, r } => c.truncate().length() + r,
        })
        .fold(0.0, f64::max)
}
