#version 460
// Slice-based rendering: view-aligned proxy slices in model space, never deformed.
#include "render_common.glsl"

layout(location = 0) in vec3 position;
layout(location = 0) out vec3 model_pos;

void main() {
    model_pos = position;
    gl_Position = P.view_proj * vec4(position, 1.0);
}
