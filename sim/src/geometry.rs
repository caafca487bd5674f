//! Ray-tracing geometry of the simulator: rays, bounding boxes, a bounding-volume hierarchy, the
//! primitive shapes (sphere, plane, box, triangle mesh) in their own object space, and instances that
//! place a shape in the world through an affine transform (non-uniform scale gives ellipsoids).

use glam::{DAffine3, DMat3, DVec3};
use std::sync::Arc;

/// Offset applied along the normal to start secondary rays off a surface.
pub const EPS: f64 = 1e-6;

/// A ray `o + t d` (`d` need not be unit length: `t` is then in units of `|d|`).
#[derive(Clone, Copy, Debug)]
pub struct Ray {
    /// Origin.
    pub o: DVec3,
    /// Direction.
    pub d: DVec3,
}

/// Axis-aligned bounding box.
#[derive(Clone, Copy, Debug)]
pub struct Aabb {
    /// Minimum corner.
    pub min: DVec3,
    /// Maximum corner.
    pub max: DVec3,
}

impl Aabb {
    /// The empty box.
    pub const EMPTY: Aabb = Aabb {
        min: DVec3::splat(f64::INFINITY),
        max: DVec3::splat(f64::NEG_INFINITY),
    };

    /// Union of two boxes.
    #[must_use]
    pub fn union(self, o: Aabb) -> Aabb {
        Aabb {
            min: self.min.min(o.min),
            max: self.max.max(o.max),
        }
    }

    /// Box grown to hold `p`.
    #[must_use]
    pub fn with(self, p: DVec3) -> Aabb {
        Aabb {
            min: self.min.min(p),
            max: self.max.max(p),
        }
    }

    /// Centre.
    #[must_use]
    pub fn centre(&self) -> DVec3 {
        (self.min + self.max) * 0.5
    }

    /// World box of this object-space box under `m`.
    #[must_use]
    pub fn transformed(&self, m: &DAffine3) -> Aabb {
        let mut b = Aabb::EMPTY;
        for i in 0..8 {
            let p = DVec3::new(
                if i & 1 == 0 { self.min.x } else { self.max.x },
                if i & 2 == 0 { self.min.y } else { self.max.y },
                if i & 4 == 0 { self.min.z } else { self.max.z },
            );
            b = b.with(m.transform_point3(p));
        }
        b
    }

    /// Slab test: entry distance if the ray meets the box before `tmax`.
    #[inline]
    #[must_use]
    pub fn hit(&self, o: DVec3, inv_d: DVec3, tmax: f64) -> Option<f64> {
        let t0 = (self.min - o) * inv_d;
        let t1 = (self.max - o) * inv_d;
        let tn = t0.min(t1).max_element().max(0.0);
        let tf = t0.max(t1).min_element().min(tmax);
        // NaN (0 * inf on a slab boundary) compares false: treat as a miss only if clearly outside.
        if tn <= tf {
            Some(tn)
        } else {
            None
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct Node {
    bounds: Aabb,
    /// Leaf: first index into `order`; inner: index of the left child (right = left + 1).
    start: u32,
    /// Leaf: number of items (> 0); inner: 0.
    count: u32,
}

/// A bounding-volume hierarchy over items given by their boxes (median split on the widest axis).
#[derive(Clone, Debug, Default)]
pub struct Bvh {
    nodes: Vec<Node>,
    order: Vec<u32>,
}

impl Bvh {
    /// Builds the hierarchy; leaves hold at most `leaf` items.
    #[must_use]
    pub fn build(boxes: &[Aabb], leaf: usize) -> Bvh {
        let mut bvh = Bvh {
            nodes: Vec::new(),
            order: (0..boxes.len() as u32).collect(),
        };
        if boxes.is_empty() {
            return bvh;
        }
        bvh.nodes.push(Node {
            bounds: Aabb::EMPTY,
            start: 0,
            count: 0,
        });
        let mut stack = vec![(0usize, 0usize, boxes.len())];
        while let Some((ni, lo, hi)) = stack.pop() {
            let mut b = Aabb::EMPTY;
            let mut cb = Aabb::EMPTY;
            for &i in &bvh.order[lo..hi] {
                b = b.union(boxes[i as usize]);
                cb = cb.with(boxes[i as usize].centre());
            }
            bvh.nodes[ni].bounds = b;
            if hi - lo <= leaf {
                bvh.nodes[ni].start = lo as u32;
                bvh.nodes[ni].count = (hi - lo) as u32;
                continue;
            }
            let ext = cb.max - cb.min;
            let axis = if ext.x >= ext.y && ext.x >= ext.z {
                0
            } else if ext.y >= ext.z {
                1
            } else {
                2
            };
            let mid = (lo + hi) / 2;
            bvh.order[lo..hi].select_nth_unstable_by(mid - lo, |&a, &c| {
                boxes[a as usize].centre()[axis].total_cmp(&boxes[c as usize].centre()[axis])
            });
            let left = bvh.nodes.len();
            bvh.nodes.push(Node {
                bounds: Aabb::EMPTY,
                start: 0,
                count: 0,
            });
            bvh.nodes.push(Node {
                bounds: Aabb::EMPTY,
                start: 0,
                count: 0,
            });
            bvh.nodes[ni].start = left as u32;
            stack.push((left, lo, mid));
            stack.push((left + 1, mid, hi));
        }
        bvh
    }

    /// Visits the items whose boxes the ray meets before `*tmax`. `f(item, tmax)` tests the item,
    /// may shrink `tmax`, and returns true to stop the traversal (any-hit queries).
    #[inline]
    pub fn traverse(&self, ray: &Ray, tmax: &mut f64, mut f: impl FnMut(u32, &mut f64) -> bool) {
        if self.nodes.is_empty() {
            return;
        }
        let inv = DVec3::ONE / ray.d;
        let mut stack = [0u32; 64];
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let node = &self.nodes[stack[sp] as usize];
            if node.bounds.hit(ray.o, inv, *tmax).is_none() {
                continue;
            }
            if node.count > 0 {
                for &i in &self.order[node.start as usize..(node.start + node.count) as usize] {
                    if f(i, tmax) {
                        return;
                    }
                }
            } else {
                stack[sp] = node.start;
                stack[sp + 1] = node.start + 1;
                sp += 2;
            }
        }
    }
}

/// A triangle mesh in object space, with optional per-vertex normals, and its own hierarchy.
#[derive(Clone, Debug)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<DVec3>,
    /// Vertex normals (empty: flat shading).
    pub normals: Vec<DVec3>,
    /// Triangles: position indices and normal indices (`u32::MAX` = none).
    pub tris: Vec<([u32; 3], [u32; 3])>,
    bvh: Bvh,
    bounds: Aabb,
}

impl Mesh {
    /// A mesh from triangles; builds the hierarchy.
    #[must_use]
    pub fn new(
        positions: Vec<DVec3>,
        normals: Vec<DVec3>,
        tris: Vec<([u32; 3], [u32; 3])>,
    ) -> Mesh {
        let boxes: Vec<Aabb> = tris
            .iter()
            .map(|(p, _)| {
                p.iter()
                    .fold(Aabb::EMPTY, |b, &i| b.with(positions[i as usize]))
            })
            .collect();
        let bounds = boxes.iter().fold(Aabb::EMPTY, |a, b| a.union(*b));
        let bvh = Bvh::build(&boxes, 4);
        Mesh {
            positions,
            normals,
            tris,
            bvh,
            bounds,
        }
    }

    /// Closest hit: `(t, normal)` in object space.
    fn intersect(&self, ray: &Ray, tmax: f64, any: bool) -> Option<(f64, DVec3)> {
        let mut best: Option<(f64, DVec3)> = None;
        let mut tm = tmax;
        self.bvh.traverse(ray, &mut tm, |i, tm| {
            let (pi, ni) = self.tris[i as usize];
            let p0 = self.positions[pi[0] as usize];
            let e1 = self.positions[pi[1] as usize] - p0;
            let e2 = self.positions[pi[2] as usize] - p0;
            let pv = ray.d.cross(e2);
            let det = e1.dot(pv);
            if det.abs() < 1e-300 {
                return false;
            }
            let inv = 1.0 / det;
            let tv = ray.o - p0;
            let u = tv.dot(pv) * inv;
            if !(0.0..=1.0).contains(&u) {
                return false;
            }
            let qv = tv.cross(e1);
            let v = ray.d.dot(qv) * inv;
            if v < 0.0 || u + v > 1.0 {
                return false;
            }
            let t = e2.dot(qv) * inv;
            if t <= 0.0 || t >= *tm {
                return false;
            }
            *tm = t;
            let n = if ni[0] != u32::MAX && !self.normals.is_empty() {
                self.normals[ni[0] as usize] * (1.0 - u - v)
                    + self.normals[ni[1] as usize] * u
                    + self.normals[ni[2] as usize] * v
            } else {
                e1.cross(e2)
            };
            best = Some((t, n));
            any
        });
        best
    }
}

/// A primitive in its object space.
#[derive(Clone, Debug)]
pub enum Shape {
    /// Sphere of `radius` at the origin.
    Sphere {
        /// Radius.
        radius: f64,
    },
    /// The plane `y = 0` with normal +Y; finite (`|x| <= hx`, `|z| <= hz`) if `half` is given.
    Plane {
        /// Half extents in x and z, or unbounded.
        half: Option<[f64; 2]>,
    },
    /// Axis-aligned box centred at the origin.
    Cuboid {
        /// Half extents.
        half: DVec3,
    },
    /// Triangle mesh.
    Mesh(Arc<Mesh>),
}

impl Shape {
    /// Object-space bounds (`None` = unbounded).
    #[must_use]
    pub fn bounds(&self) -> Option<Aabb> {
        match self {
            Shape::Sphere { radius } => Some(Aabb {
                min: DVec3::splat(-radius),
                max: DVec3::splat(*radius),
            }),
            Shape::Plane {
                half: Some([hx, hz]),
            } => Some(Aabb {
                min: DVec3::new(-hx, -1e-9, -hz),
                max: DVec3::new(*hx, 1e-9, *hz),
            }),
            Shape::Plane { half: None } => None,
            Shape::Cuboid { half } => Some(Aabb {
                min: -*half,
                max: *half,
            }),
            Shape::Mesh(m) => Some(m.bounds),
        }
    }

    /// True for shapes that cannot shadow or reflect onto themselves (sphere, box, plane).
    #[must_use]
    pub fn is_convex(&self) -> bool {
        !matches!(self, Shape::Mesh(_))
    }

    /// Object-space hit `(t, unnormalised outward normal)` with `t` in `(0, tmax)`.
    #[must_use]
    pub fn intersect(&self, ray: &Ray, tmax: f64, any: bool) -> Option<(f64, DVec3)> {
        match self {
            Shape::Sphere { radius } => {
                let a = ray.d.length_squared();
                let b = ray.o.dot(ray.d);
                let c = ray.o.length_squared() - radius * radius;
                let disc = b * b - a * c;
                if disc < 0.0 {
                    return None;
                }
                let s = disc.sqrt();
                let mut t = (-b - s) / a;
                if t <= 0.0 {
                    t = (-b + s) / a;
                }
                if t <= 0.0 || t >= tmax {
                    return None;
                }
                Some((t, ray.o + ray.d * t))
            }
            Shape::Plane { half } => {
                if ray.d.y.abs() < 1e-300 {
                    return None;
                }
                let t = -ray.o.y / ray.d.y;
                if t <= 0.0 || t >= tmax {
                    return None;
                }
                if let Some([hx, hz]) = half {
                    let p = ray.o + ray.d * t;
                    if p.x.abs() > *hx || p.z.abs() > *hz {
                        return None;
                    }
                }
                Some((t, DVec3::Y))
            }
            Shape::Cuboid { half } => {
                let inv = DVec3::ONE / ray.d;
                let t0 = (-*half - ray.o) * inv;
                let t1 = (*half - ray.o) * inv;
                let tn = t0.min(t1);
                let tf = t0.max(t1);
                let tnear = tn.max_element();
                let tfar = tf.min_element();
                if tnear > tfar {
                    return None;
                }
                let (t, axis_from) = if tnear > 0.0 { (tnear, tn) } else { (tfar, tf) };
                if t <= 0.0 || t >= tmax {
                    return None;
                }
                let target = if tnear > 0.0 { tnear } else { tfar };
                let p = ray.o + ray.d * t;
                let mut n = DVec3::ZERO;
                for k in 0..3 {
                    if axis_from[k] == target {
                        n[k] = p[k].signum();
                        break;
                    }
                }
                Some((t, n))
            }
            Shape::Mesh(m) => m.intersect(ray, tmax, any),
        }
    }
}

/// A shape placed in the world.
#[derive(Clone, Debug)]
pub struct Instance {
    /// The shape.
    pub shape: Shape,
    /// Index of the material in the scene.
    pub material: usize,
    /// Index of the scene object it came from.
    pub object: usize,
    /// Object → world.
    pub to_world: DAffine3,
    /// World → object.
    pub to_object: DAffine3,
    /// Normal matrix (inverse transpose of the linear part).
    pub normal_mat: DMat3,
}

impl Instance {
    /// Places `shape` with `to_world`.
    #[must_use]
    pub fn new(shape: Shape, material: usize, object: usize, to_world: DAffine3) -> Self {
        let to_object = to_world.inverse();
        let normal_mat = to_object.matrix3.transpose();
        Self {
            shape,
            material,
            object,
            to_world,
            to_object,
            normal_mat,
        }
    }
}

/// A world hit.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Distance along the (unit) world ray.
    pub t: f64,
    /// World position.
    pub p: DVec3,
    /// Unit world normal, facing the incoming ray.
    pub n: DVec3,
    /// Object-space position (texture coordinates).
    pub p_obj: DVec3,
    /// Index of the instance.
    pub instance: usize,
}

/// All instances at one time, with a hierarchy over the bounded ones.
#[derive(Clone, Debug)]
pub struct World {
    /// Instances.
    pub instances: Vec<Instance>,
    bounded: Vec<usize>,
    unbounded: Vec<usize>,
    bvh: Bvh,
}

impl World {
    /// Builds the hierarchy over `instances`.
    #[must_use]
    pub fn new(instances: Vec<Instance>) -> World {
        let mut bounded = Vec::new();
        let mut unbounded = Vec::new();
        let mut boxes = Vec::new();
        for (i, inst) in instances.iter().enumerate() {
            match inst.shape.bounds() {
                Some(b) => {
                    bounded.push(i);
                    boxes.push(b.transformed(&inst.to_world));
                }
                None => unbounded.push(i),
            }
        }
        let bvh = Bvh::build(&boxes, 2);
        World {
            instances,
            bounded,
            unbounded,
            bvh,
        }
    }

    #[inline]
    fn test(&self, i: usize, ray: &Ray, tmax: f64, any: bool) -> Option<(f64, DVec3)> {
        let inst = &self.instances[i];
        let r = Ray {
            o: inst.to_object.transform_point3(ray.o),
            d: inst.to_object.transform_vector3(ray.d),
        };
        inst.shape.intersect(&r, tmax, any)
    }

    /// Closest hit of a unit-direction ray.
    #[must_use]
    pub fn intersect(&self, ray: &Ray, tmax: f64) -> Option<Hit> {
        let mut best: Option<(f64, usize, DVec3)> = None;
        let mut tm = tmax;
        for &i in &self.unbounded {
            if let Some((t, n)) = self.test(i, ray, tm, false) {
                tm = t;
                best = Some((t, i, n));
            }
        }
        self.bvh.traverse(ray, &mut tm, |k, tm| {
            let i = self.bounded[k as usize];
            if let Some((t, n)) = self.test(i, ray, *tm, false) {
                *tm = t;
                best = Some((t, i, n));
            }
            false
        });
        best.map(|(t, i, n_obj)| {
            let inst = &self.instances[i];
            let p = ray.o + ray.d * t;
            let mut n = (inst.normal_mat * n_obj).normalize();
            if n.dot(ray.d) > 0.0 {
                n = -n;
            }
            Hit {
                t,
                p,
                n,
                p_obj: inst.to_object.transform_point3(p),
                instance: i,
            }
        })
    }

    /// True if anything blocks the ray before `tmax`, ignoring instance `skip` (a convex shape that
    /// cannot shadow itself).
    #[must_use]
    pub fn occluded(&self, ray: &Ray, tmax: f64, skip: Option<usize>) -> bool {
        for &i in &self.unbounded {
            if Some(i) != skip && self.test(i, ray, tmax, true).is_some() {
                return true;
            }
        }
        let mut hit = false;
        let mut tm = tmax;
        self.bvh.traverse(ray, &mut tm, |k, tm| {
            let i = self.bounded[k as usize];
            if Some(i) != skip && self.test(i, ray, *tm, true).is_some() {
                hit = true;
                return true;
            }
            false
        });
        hit
    }
}
