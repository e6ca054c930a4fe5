//! Fuzz target: the point-cloud reader of `boothcap-formats` (PCD ascii/binary, PLY
//! ascii/binary; `boothcap register` reads other tools' files with it) and the mesh reader of
//! `boothcap-scan` (STL, PLY through the same `formats::ply` parser, OBJ; `PUT
//! /api/sessions/{id}/mesh` hands it what a client uploads). Any bytes give a cloud, a mesh or an
//! error, never a panic and never an allocation a header's count asks for but the file does not
//! hold.
#![no_main]

use boothcap_formats::pointcloud_read::{read_pcd, read_ply, read_point_cloud};
use boothcap_scan::{MeshFormat, read_mesh};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let _ = read_point_cloud(bytes);
    let _ = read_pcd(bytes);
    let _ = read_ply(bytes);
    for format in [MeshFormat::Stl, MeshFormat::Ply, MeshFormat::Obj] {
        let _ = read_mesh(bytes, format);
    }
});
