#version 330
// Orthographic light view fitted to the scene's bounding sphere. Positions are recentred on the
// sphere's centre (float32 keeps its low bits there) and scaled by 1 / radius, so x, y, z all
// lie in [-1, 1]. Window depth = 0.5 - 0.5 * (p . l) / radius: nearer the light = smaller.
uniform vec3 light_t;
uniform vec3 light_b;
uniform vec3 light_l;
uniform float inv_radius;

in vec3 in_position;

void main() {
    gl_Position = vec4(dot(in_position, light_t) * inv_radius,
                       dot(in_position, light_b) * inv_radius,
                       -dot(in_position, light_l) * inv_radius, 1.0);
}
