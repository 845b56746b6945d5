// The GPU-side control block of a ChainMail deformation (std430, all uint; mirrored by
// `ChainMailState` in src/stages/chainmail.rs, field for field).
struct ChainMailState {
    uint pass;            // number of the pass now running (global, never reset; starts at 1)
    uint dispatch_x;      // vkCmdDispatchIndirect arguments of the next pass
    uint dispatch_y;
    uint dispatch_z;
    uint moved;           // elements moved in the current pass (atomic)
    uint bbox_min_x;      // bounding box of this pass's moved elements (atomicMin / atomicMax),
    uint bbox_min_y;      // max inclusive
    uint bbox_min_z;
    uint bbox_max_x;
    uint bbox_max_y;
    uint bbox_max_z;
    uint region_min_x;    // active region: union of all regions so far, grown by one; max exclusive
    uint region_min_y;
    uint region_min_z;
    uint region_max_x;
    uint region_max_y;
    uint region_max_z;
    uint passes_run;      // passes of this deformation that ran (had work)
    uint moved_total;     // sum of moved counts
    uint converged;       // 1 once a pass moved nothing
    uint last_moved;      // moved count of the last pass that ran
    uint max_passes;      // the pass cap: no pass runs beyond it
    uint log_capacity;    // entries of the per-pass moved log
    uint _pad;
};
