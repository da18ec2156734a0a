// Shared by every kernel launched on a linear grid: the launcher (gpu::linear_grid) spreads a
// long grid over x, y and z to respect the 65535-workgroups-per-dimension limit.
fn linear_workgroup(wid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return wid.x + nwg.x * (wid.y + nwg.y * wid.z);
}
