//! The demonstrated spray on the part: a spray-gun model and the film it lays on a mesh.
//!
//! The gun ([`SprayGun`]) sends paint solids at `flow_m3ps` out along its spray axis (the TCP's
//! z) into a cone of `cone_half_angle_rad`; a fraction `transfer_efficiency` reaches the part.
//! Within the cone the paint is spread over solid angle by a [`Deposition`] profile of the
//! normalised radius `ρ = tan θ / tan θ_max` (θ the angle off the axis; ρ is the radial position
//! on a plane square to the axis, 1 at the cone's edge): a Gaussian `exp(−ρ²/2σ²)` or a beta
//! profile `(1 − ρ²)^(β−1)`, normalised so that the flux over the cone's solid angle is one.
//! A surface point at distance `d` from the gun, whose normal is at angle `α` to the ray
//! from the gun, then grows at
//!
//! ```text
//! dh/dt = η · Q · f(θ) · cos α / d²        (f = profile / ∫cone profile dΩ, per steradian)
//! ```
//!
//! (the inverse-square and cosine laws of a spray spreading from a point). [`simulate_film`]
//! integrates this over the gun's demonstrated path (TCP poses over time, interpolated between
//! samples in sub-steps of at most `max_step_m` and `max_step_rad`) while the trigger is on,
//! at every vertex of the mesh; faces turned away from the gun get nothing. Not modelled: one
//! part of the mesh shadowing another from the spray, overspray bouncing, flow of wet paint.
//!
//! [`spray_geometry`] measures a sample's stand-off (from the TCP along the spray axis to the
//! surface) and its angle to the surface normal, by ray casting ([`MeshRaycaster`]).

use boothcap_geometry::math::{Isometry3, Point3, UnitQuaternion, Vector3};

use crate::ScanError;
use crate::mesh::Mesh;
use crate::raycast_mesh::{MeshHit, MeshRaycaster};

/// How the paint is spread over the cone.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Deposition {
    /// `exp(−ρ²/2σ²)`, cut at the cone's edge (ρ = 1); `sigma` in units of ρ.
    Gaussian { sigma: f64 },
    /// `(1 − ρ²)^(β−1)`: β = 1 uniform, larger β more peaked, zero at the edge for β > 1.
    Beta { beta: f64 },
}

impl Deposition {
    /// The profile's value at normalised radius `rho` (0 at the axis, 1 at the cone's edge).
    pub fn at(&self, rho: f64) -> f64 {
        if !(0.0..=1.0).contains(&rho) {
            return 0.0;
        }
        match *self {
            Self::Gaussian { sigma } => (-rho * rho / (2.0 * sigma * sigma)).exp(),
            Self::Beta { beta } => (1.0 - rho * rho).max(0.0).powf(beta - 1.0),
        }
    }
}

/// A spray gun.
#[derive(Clone, Debug, PartialEq)]
pub struct SprayGun {
    /// The cone's half angle about the spray axis, radians.
    pub cone_half_angle_rad: f64,
    /// Paint solids leaving the gun, m³/s (the dry film's volume).
    pub flow_m3ps: f64,
    /// The fraction of the solids that lands on the part, 0–1.
    pub transfer_efficiency: f64,
    pub deposition: Deposition,
    /// Points farther than this from the gun get nothing, metres.
    pub max_range_m: f64,
    /// `1 / ∫cone profile dΩ`, set by [`SprayGun::new`].
    norm_per_sr: f64,
}

impl SprayGun {
    /// A gun; its profile is normalised here (numerically, over the cone's solid angle).
    pub fn new(
        cone_half_angle_rad: f64,
        flow_m3ps: f64,
        transfer_efficiency: f64,
        deposition: Deposition,
    ) -> Result<Self, ScanError> {
        if !(cone_half_angle_rad > 0.0 && cone_half_angle_rad < 1.5) {
            return Err(ScanError::BadOption(
                "cone_half_angle_rad (between 0 and 1.5)",
            ));
        }
        if !(flow_m3ps.is_finite() && flow_m3ps > 0.0) {
            return Err(ScanError::BadOption("flow_m3ps"));
        }
        if !(transfer_efficiency > 0.0 && transfer_efficiency <= 1.0) {
            return Err(ScanError::BadOption("transfer_efficiency (0 to 1)"));
        }
        match deposition {
            Deposition::Gaussian { sigma } if !(sigma.is_finite() && sigma > 0.0) => {
                return Err(ScanError::BadOption("Gaussian sigma"));
            }
            Deposition::Beta { beta } if !(beta.is_finite() && beta >= 1.0) => {
                return Err(ScanError::BadOption("beta (at least 1)"));
            }
            _ => {}
        }
        let tan_max = cone_half_angle_rad.tan();
        // ∫₀^θmax g(tan θ / tan θmax) 2π sin θ dθ by Simpson's rule: the profile is smooth
        // inside the cone, so 4000 panels are exact to far below the film's 2 %.
        let n = 4000;
        let h = cone_half_angle_rad / n as f64;
        let integrand =
            |theta: f64| deposition.at(theta.tan() / tan_max) * std::f64::consts::TAU * theta.sin();
        let mut sum = integrand(0.0) + integrand(cone_half_angle_rad);
        for k in 1..n {
            let w = if k % 2 == 1 { 4.0 } else { 2.0 };
            sum += w * integrand(k as f64 * h);
        }
        let total_sr = sum * h / 3.0;
        Ok(Self {
            cone_half_angle_rad,
            flow_m3ps,
            transfer_efficiency,
            deposition,
            max_range_m: 2.0,
            norm_per_sr: 1.0 / total_sr,
        })
    }

    /// The share of the paint sent per steradian at `theta_rad` off the axis (integrates to 1
    /// over the cone).
    pub fn flux_per_sr(&self, theta_rad: f64) -> f64 {
        if !(0.0..=self.cone_half_angle_rad).contains(&theta_rad) {
            return 0.0;
        }
        self.deposition
            .at(theta_rad.tan() / self.cone_half_angle_rad.tan())
            * self.norm_per_sr
    }

    /// The film's growth rate at `point` with unit `normal` (facing out of the material) while
    /// the gun is at `world_from_tcp` and spraying, m/s.
    pub fn rate_mps(
        &self,
        world_from_tcp: &Isometry3<f64>,
        point: &Point3<f64>,
        normal: &Vector3<f64>,
    ) -> f64 {
        let origin = world_from_tcp.translation.vector;
        let axis = world_from_tcp.rotation * Vector3::z();
        self.rate_from(&origin, &axis, point, normal)
    }

    fn rate_from(
        &self,
        origin: &Vector3<f64>,
        axis: &Vector3<f64>,
        point: &Point3<f64>,
        normal: &Vector3<f64>,
    ) -> f64 {
        let r = point.coords - origin;
        let d2 = r.norm_squared();
        let along = r.dot(axis);
        if along <= 0.0 || d2 <= 0.0 || d2 > self.max_range_m * self.max_range_m {
            return 0.0;
        }
        let d = d2.sqrt();
        let cos_incidence = -r.dot(normal) / d;
        if cos_incidence <= 0.0 {
            return 0.0;
        }
        let theta = (along / d).clamp(-1.0, 1.0).acos();
        self.transfer_efficiency * self.flow_m3ps * self.flux_per_sr(theta) * cos_incidence / d2
    }
}

/// One pose of the gun: its TCP (origin at the nozzle, z the spray axis) at a time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GunSample {
    pub t_s: f64,
    pub world_from_tcp: Isometry3<f64>,
}

/// How finely the path is integrated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FilmOptions {
    /// The gun moves at most this far per sub-step, metres.
    pub max_step_m: f64,
    /// And turns at most this much, radians.
    pub max_step_rad: f64,
}

impl Default for FilmOptions {
    fn default() -> Self {
        Self {
            max_step_m: 0.002,
            max_step_rad: 0.01,
        }
    }
}

/// The simulated film: thickness per vertex, with what the statistics weigh it by.
#[derive(Clone, Debug, PartialEq)]
pub struct Film {
    /// Dry film thickness at each vertex, micrometres.
    pub thickness_um: Vec<f64>,
    /// The area each vertex stands for (a third of each triangle it is a corner of), m².
    pub vertex_area_m2: Vec<f64>,
    /// How long the trigger was on over the path, seconds.
    pub spray_s: f64,
}

/// A film's figures against a target range (serialised as they are: the film report's fields).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct FilmStats {
    pub min_um: f64,
    /// Area-weighted, like the three below.
    pub mean_um: f64,
    pub max_um: f64,
    pub std_um: f64,
    /// `1 − std / mean`: 1 for an even film.
    pub uniformity: f64,
    /// The share of the area within `[target_min_um, target_max_um]`.
    pub coverage: f64,
    /// Below the range ("bare").
    pub thin_fraction: f64,
    /// Above it ("flooded").
    pub thick_fraction: f64,
    pub area_m2: f64,
}

/// Unit vertex normals (area-weighted mean of the faces around each vertex; zero for a vertex
/// no triangle uses) and each vertex's share of the area.
pub fn vertex_normals_and_areas(mesh: &Mesh) -> (Vec<Vector3<f64>>, Vec<f64>) {
    let mut normals = vec![Vector3::zeros(); mesh.vertices_m.len()];
    let mut areas = vec![0.0; mesh.vertices_m.len()];
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| Vector3::from(mesh.vertices_m[i as usize].map(f64::from)));
        // |cross| is twice the area: the cross product itself weights the normal by area.
        let n = (b - a).cross(&(c - a));
        let third = n.norm() / 6.0;
        for &i in t {
            normals[i as usize] += n;
            areas[i as usize] += third;
        }
    }
    for n in &mut normals {
        let len = n.norm();
        if len > 0.0 {
            *n /= len;
        }
    }
    (normals, areas)
}

/// The time the trigger is on within `[t0, t1]`, and the middle of that time (for the midpoint
/// rule); `on_intervals_s` are `(on, off)` pairs in seconds.
fn on_time(on_intervals_s: &[(f64, f64)], t0: f64, t1: f64) -> (f64, f64) {
    let (mut total, mut weighted) = (0.0, 0.0);
    for &(on, off) in on_intervals_s {
        let (a, b) = (on.max(t0), off.min(t1));
        if b > a {
            total += b - a;
            weighted += (b - a) * (a + b) / 2.0;
        }
    }
    if total > 0.0 {
        (total, weighted / total)
    } else {
        (0.0, (t0 + t1) / 2.0)
    }
}

/// The pose at `t` between two samples: position linear, rotation by slerp.
fn interpolate(a: &GunSample, b: &GunSample, t: f64) -> Isometry3<f64> {
    let span = b.t_s - a.t_s;
    let s = if span > 0.0 {
        ((t - a.t_s) / span).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let p =
        a.world_from_tcp.translation.vector * (1.0 - s) + b.world_from_tcp.translation.vector * s;
    let q: UnitQuaternion<f64> = a
        .world_from_tcp
        .rotation
        .try_slerp(&b.world_from_tcp.rotation, s, 1e-12)
        .unwrap_or(a.world_from_tcp.rotation);
    Isometry3::from_parts(p.into(), q)
}

/// The film `gun` lays on `mesh` along `samples` (in time order) while the trigger is on
/// (`on_intervals_s`: `(on, off)` times, seconds, on the samples' clock). The mesh and the
/// poses are in the same frame, metres.
pub fn simulate_film(
    mesh: &Mesh,
    gun: &SprayGun,
    samples: &[GunSample],
    on_intervals_s: &[(f64, f64)],
    options: &FilmOptions,
) -> Result<Film, ScanError> {
    if !(options.max_step_m > 0.0 && options.max_step_rad > 0.0) {
        return Err(ScanError::BadOption("max_step_m and max_step_rad"));
    }
    if samples
        .windows(2)
        .any(|w| w[1].t_s.partial_cmp(&w[0].t_s).is_none_or(|o| o.is_lt()))
    {
        return Err(ScanError::BadOption("samples' t_s (in time order)"));
    }
    // The sub-steps: a spraying pose (origin, axis) and how long it sprays, seconds.
    let mut steps: Vec<(Vector3<f64>, Vector3<f64>, f64)> = Vec::new();
    for w in samples.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        if on_time(on_intervals_s, a.t_s, b.t_s).0 <= 0.0 {
            continue;
        }
        let moved =
            (b.world_from_tcp.translation.vector - a.world_from_tcp.translation.vector).norm();
        let turned = a
            .world_from_tcp
            .rotation
            .angle_to(&b.world_from_tcp.rotation);
        let n = ((moved / options.max_step_m).max(turned / options.max_step_rad))
            .ceil()
            .clamp(1.0, 1e6) as usize;
        let dt = (b.t_s - a.t_s) / n as f64;
        for k in 0..n {
            let t0 = a.t_s + dt * k as f64;
            let (sprayed, mid) = on_time(on_intervals_s, t0, t0 + dt);
            if sprayed > 0.0 {
                let pose = interpolate(a, b, mid);
                steps.push((
                    pose.translation.vector,
                    pose.rotation * Vector3::z(),
                    sprayed,
                ));
            }
        }
    }
    let (normals, vertex_area_m2) = vertex_normals_and_areas(mesh);
    let chunks = crate::par_chunks(mesh.vertices_m.len(), |range| {
        range
            .map(|i| {
                let p = Point3::from(mesh.vertices_m[i].map(f64::from));
                let n = &normals[i];
                let h_m: f64 = steps
                    .iter()
                    .map(|(o, axis, dt)| gun.rate_from(o, axis, &p, n) * dt)
                    .sum();
                h_m * 1e6
            })
            .collect::<Vec<f64>>()
    });
    let spray_s = steps.iter().map(|s| s.2).sum();
    Ok(Film {
        thickness_um: chunks.into_iter().flatten().collect(),
        vertex_area_m2,
        spray_s,
    })
}

impl Film {
    /// The film's figures against `[target_min_um, target_max_um]`, over the vertices
    /// `include` keeps (all of them with `|_| true`), weighted by area.
    pub fn stats(
        &self,
        target_min_um: f64,
        target_max_um: f64,
        include: impl Fn(usize) -> bool,
    ) -> FilmStats {
        let (mut area, mut sum, mut sum_sq, mut within, mut thin, mut thick) =
            (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        let (mut min_um, mut max_um) = (f64::INFINITY, f64::NEG_INFINITY);
        for (i, (&h, &a)) in self
            .thickness_um
            .iter()
            .zip(&self.vertex_area_m2)
            .enumerate()
        {
            if a <= 0.0 || !include(i) {
                continue;
            }
            area += a;
            sum += a * h;
            sum_sq += a * h * h;
            min_um = min_um.min(h);
            max_um = max_um.max(h);
            if h < target_min_um {
                thin += a;
            } else if h > target_max_um {
                thick += a;
            } else {
                within += a;
            }
        }
        let share = |x: f64| if area > 0.0 { x / area } else { 0.0 };
        let mean_um = share(sum);
        let std_um = (share(sum_sq) - mean_um * mean_um).max(0.0).sqrt();
        FilmStats {
            min_um: if area > 0.0 { min_um } else { 0.0 },
            mean_um,
            max_um: if area > 0.0 { max_um } else { 0.0 },
            std_um,
            uniformity: if mean_um > 0.0 {
                1.0 - std_um / mean_um
            } else {
                0.0
            },
            coverage: share(within),
            thin_fraction: share(thin),
            thick_fraction: share(thick),
            area_m2: area,
        }
    }
}

/// Where a gun pose's spray axis meets the surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SprayGeometry {
    /// From the TCP along the spray axis to the surface, metres.
    pub stand_off_m: f64,
    /// Between the spray axis (reversed) and the surface's outward normal, radians: 0 square
    /// on, π/2 grazing, beyond π/2 when the axis meets a face from behind.
    pub angle_to_normal_rad: f64,
    pub hit: MeshHit,
}

/// The stand-off and angle of the gun at `world_from_tcp` to the surface ahead of it, within
/// `max_distance_m`; `None` when its axis misses the mesh.
pub fn spray_geometry(
    caster: &MeshRaycaster,
    world_from_tcp: &Isometry3<f64>,
    max_distance_m: f64,
) -> Option<SprayGeometry> {
    let origin = Point3::from(world_from_tcp.translation.vector);
    let axis = world_from_tcp.rotation * Vector3::z();
    let hit = caster.cast(&origin, &axis, max_distance_m)?;
    Some(SprayGeometry {
        stand_off_m: hit.distance_m,
        angle_to_normal_rad: (-axis.dot(&hit.normal)).clamp(-1.0, 1.0).acos(),
        hit,
    })
}

/// A colour for `value` on a blue → cyan → green → yellow → red ramp over `[lo, hi]`
/// (values outside clamp to the ends): what the thickness PLY's vertices are painted with.
pub fn ramp_rgb(value: f64, lo: f64, hi: f64) -> [u8; 3] {
    let s = if hi > lo {
        ((value - lo) / (hi - lo)).clamp(0.0, 1.0)
    } else {
        0.0
    };
    const STOPS: [[f64; 3]; 5] = [
        [0.0, 0.0, 255.0],
        [0.0, 255.0, 255.0],
        [0.0, 255.0, 0.0],
        [255.0, 255.0, 0.0],
        [255.0, 0.0, 0.0],
    ];
    let x = s * 4.0;
    let k = (x.floor() as usize).min(3);
    let f = x - k as f64;
    [0, 1, 2].map(|c| (STOPS[k][c] * (1.0 - f) + STOPS[k + 1][c] * f).round() as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_profile_spreads_all_the_paint_over_the_cone() {
        for deposition in [
            Deposition::Gaussian { sigma: 0.4 },
            Deposition::Beta { beta: 2.5 },
            Deposition::Beta { beta: 1.0 },
        ] {
            let gun = SprayGun::new(0.35, 1e-7, 0.6, deposition).expect("gun");
            // A coarse independent quadrature (midpoint rule) of f over the cone: 1.
            let n = 20_000;
            let h = gun.cone_half_angle_rad / n as f64;
            let total: f64 = (0..n)
                .map(|k| {
                    let t = (k as f64 + 0.5) * h;
                    gun.flux_per_sr(t) * std::f64::consts::TAU * t.sin() * h
                })
                .sum();
            assert!((total - 1.0).abs() < 1e-4, "{deposition:?}: {total}");
            assert_eq!(gun.flux_per_sr(0.36), 0.0);
        }
        assert!(SprayGun::new(0.0, 1e-7, 0.6, Deposition::Beta { beta: 2.0 }).is_err());
        assert!(SprayGun::new(0.3, 1e-7, 1.5, Deposition::Beta { beta: 2.0 }).is_err());
        assert!(SprayGun::new(0.3, 1e-7, 0.5, Deposition::Gaussian { sigma: 0.0 }).is_err());
    }

    #[test]
    fn the_trigger_s_time_is_cut_to_each_step() {
        let on = [(1.0, 2.0), (3.0, 3.5)];
        assert_eq!(on_time(&on, 0.0, 0.5), (0.0, 0.25));
        assert_eq!(on_time(&on, 1.5, 2.5), (0.5, 1.75));
        let (t, mid) = on_time(&on, 0.0, 4.0);
        assert!((t - 1.5).abs() < 1e-12);
        assert!((mid - (1.0 * 1.5 + 0.5 * 3.25) / 1.5).abs() < 1e-12);
    }

    #[test]
    fn the_ramp_runs_blue_to_red() {
        assert_eq!(ramp_rgb(0.0, 0.0, 1.0), [0, 0, 255]);
        assert_eq!(ramp_rgb(0.5, 0.0, 1.0), [0, 255, 0]);
        assert_eq!(ramp_rgb(9.0, 0.0, 1.0), [255, 0, 0]);
    }
}
