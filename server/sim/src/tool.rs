//! The simulated tool's orientation over time: a rest orientation turned by a smooth yaw,
//! pitch and roll wobble (a painter's wrist), the TCP (nozzle tip) in the tool frame, the
//! pivot mode in which the path drives the tip while the gun turns about it, and the aim mode
//! in which the path drives a point the gun's spray axis stays aimed at.

use boothcap_geometry::math::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// `booth_from_tool`'s rotation over time: `Rz(yaw) · Ry(pitch) · Rx(roll)` (z-y-x intrinsic:
/// yaw about the booth's vertical, pitch about the tool's y, roll about the tool's x), each
/// angle `rest_rad[i] + amplitude_rad[i] · sin(2π t / period_ns[i] + phase_rad[i])`.
///
/// Times are reduced modulo each period in integer arithmetic first, so angles stay exact at
/// Unix-time nanoseconds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Attitude {
    /// Yaw, pitch, roll at rest, radians.
    pub rest_rad: [f64; 3],
    /// Wobble amplitudes of yaw, pitch, roll, radians.
    pub amplitude_rad: [f64; 3],
    /// Wobble periods of yaw, pitch, roll, ns (0 or less: that angle does not wobble).
    pub period_ns: [i64; 3],
    /// Wobble phases, radians.
    pub phase_rad: [f64; 3],
}

impl Attitude {
    /// A tool that keeps the orientation `yaw, pitch, roll` (radians).
    pub fn fixed(rest_rad: [f64; 3]) -> Self {
        Self {
            rest_rad,
            amplitude_rad: [0.0; 3],
            period_ns: [0; 3],
            phase_rad: [0.0; 3],
        }
    }

    /// Yaw, pitch and roll at `t_ns`, radians.
    pub fn angles_rad_at(&self, t_ns: i64) -> [f64; 3] {
        let mut out = self.rest_rad;
        for (i, angle) in out.iter_mut().enumerate() {
            let period = self.period_ns[i];
            if period > 0 && self.amplitude_rad[i] != 0.0 {
                let phase = TAU * (t_ns.rem_euclid(period) as f64 / period as f64);
                *angle += self.amplitude_rad[i] * (phase + self.phase_rad[i]).sin();
            }
        }
        out
    }

    /// The rotation of `booth_from_tool` at `t_ns`.
    pub fn rotation_at(&self, t_ns: i64) -> UnitQuaternion<f64> {
        let [yaw, pitch, roll] = self.angles_rad_at(t_ns);
        UnitQuaternion::from_euler_angles(roll, pitch, yaw)
    }
}

/// A tool that turns: its attitude, its TCP and how the path drives it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimTool {
    /// The name a tracker of the tool gives it (the rigid body's name).
    pub name: String,
    pub attitude: Attitude,
    /// The TCP (the gun's nozzle tip) in the tool frame, metres from the tool point.
    pub tcp_tool_m: Vector3<f64>,
    /// The path drives the TCP instead of the tool point: the user turns the gun about its
    /// fixed nozzle tip (a pivot calibration) when the path is static.
    pub pivot: bool,
    /// The path drives the point the spray axis is aimed at (an aim calibration when the path
    /// is static); not with `pivot`.
    #[serde(default)]
    pub aim: Option<SimAim>,
}

/// A gun kept aimed at the path's point along its spray axis, from a stand-off that varies.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimAim {
    /// The spray axis in the tool frame, unit length (the truth an aim calibration recovers).
    pub axis_tool: Vector3<f64>,
    /// Mean stand-off from the TCP to the aimed-at point, metres.
    pub stand_off_m: f64,
    /// Half the stand-off's range, metres (it varies as a sine).
    pub stand_off_amplitude_m: f64,
    /// The stand-off's period, ns.
    pub period_ns: i64,
}

impl SimAim {
    /// The stand-off at `t_ns`, metres.
    pub fn stand_off_m_at(&self, t_ns: i64) -> f64 {
        if self.period_ns <= 0 {
            return self.stand_off_m;
        }
        let phase = TAU * (t_ns.rem_euclid(self.period_ns) as f64 / self.period_ns as f64);
        self.stand_off_m + self.stand_off_amplitude_m * phase.sin()
    }
}

impl SimTool {
    /// `booth_from_tool` at `t_ns` when the scenario's path is at `path_m`: the tool frame's
    /// origin is the tool point (where marker offsets start).
    pub fn booth_from_tool(&self, path_m: &Point3<f64>, t_ns: i64) -> Isometry3<f64> {
        let rotation = self.attitude.rotation_at(t_ns);
        let origin = if let Some(aim) = &self.aim {
            let tcp = path_m - rotation * aim.axis_tool * aim.stand_off_m_at(t_ns);
            tcp - rotation * self.tcp_tool_m
        } else if self.pivot {
            path_m - rotation * self.tcp_tool_m
        } else {
            *path_m
        };
        Isometry3::from_parts(Translation3::from(origin.coords), rotation)
    }

    /// The TCP in the booth frame for a tool pose.
    pub fn tcp_booth_m(&self, booth_from_tool: &Isometry3<f64>) -> Point3<f64> {
        booth_from_tool * Point3::from(self.tcp_tool_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn attitude_wobbles_smoothly_about_its_rest() {
        let a = Attitude {
            rest_rad: [0.5, 0.0, 0.0],
            amplitude_rad: [0.2, 0.1, 0.05],
            period_ns: [3_000_000_000, 2_000_000_000, 5_000_000_000],
            phase_rad: [0.0; 3],
        };
        let t0 = 30_000_000_000 * 56_666_666;
        let [yaw, pitch, roll] = a.angles_rad_at(t0 + 750_000_000);
        assert!((yaw - (0.5 + 0.2 * (TAU * 0.25).sin())).abs() < 1e-12);
        assert!((pitch - 0.1 * (TAU * 0.375).sin()).abs() < 1e-12);
        assert!((roll - 0.05 * (TAU * 0.15).sin()).abs() < 1e-12);
        // One 33 ms frame apart, the rotation changes by well under a degree.
        let step = a.rotation_at(t0).angle_to(&a.rotation_at(t0 + 33_333_333));
        assert!(step < 1.5f64.to_radians(), "{step}");
        assert_eq!(
            Attitude::fixed([0.0; 3]).rotation_at(t0),
            UnitQuaternion::identity()
        );
    }

    /// A painter's wrist: yaw, pitch and roll wobbling by 0.4, 0.3 and 0.2 rad.
    fn wrist() -> Attitude {
        Attitude {
            rest_rad: [0.0; 3],
            amplitude_rad: [0.4, 0.3, 0.2],
            period_ns: [3_000_000_000, 2_000_000_000, 5_000_000_000],
            phase_rad: [0.0; 3],
        }
    }

    #[test]
    fn a_pivoting_tool_keeps_its_tip_on_the_path() {
        let tool = SimTool {
            name: "gun".to_owned(),
            attitude: wrist(),
            tcp_tool_m: Vector3::new(0.15, 0.0, -0.05),
            pivot: true,
            aim: None,
        };
        let tip = Point3::new(0.1, 0.2, 1.0);
        for k in 0..50 {
            let pose = tool.booth_from_tool(&tip, k * 100_000_000);
            assert!((tool.tcp_booth_m(&pose) - tip).norm() < 1e-12);
        }
    }

    #[test]
    fn an_aiming_tool_keeps_its_spray_axis_on_the_path() {
        let axis = Vector3::new(0.97, 0.0, -0.24).normalize();
        let tool = SimTool {
            name: "gun".to_owned(),
            attitude: wrist(),
            tcp_tool_m: Vector3::new(0.15, 0.0, -0.05),
            pivot: false,
            aim: Some(SimAim {
                axis_tool: axis,
                stand_off_m: 0.3,
                stand_off_amplitude_m: 0.05,
                period_ns: 3_100_000_000,
            }),
        };
        let target = Point3::new(0.1, 0.2, 1.0);
        let mut stand_offs = Vec::new();
        for k in 0..50 {
            let pose = tool.booth_from_tool(&target, k * 100_000_000);
            let to_target = target - tool.tcp_booth_m(&pose);
            let along = pose.rotation * axis;
            assert!(
                to_target.normalize().cross(&along).norm() < 1e-12 && to_target.dot(&along) > 0.0
            );
            stand_offs.push(to_target.norm());
        }
        let (lo, hi) = stand_offs
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
        assert!(lo < 0.26 && hi > 0.34 && lo >= 0.25 - 1e-9, "{lo} {hi}");
    }
}
