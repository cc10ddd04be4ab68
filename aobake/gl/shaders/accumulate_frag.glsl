#version 400
// A batch of up to MAX_BATCH lights' contributions at every surface point of the bake.
//
// The point target is laid out compactly: fragment (x, y) is point y * width + x. Its surface
// point, shading normal and geometric normal come from float32 textures written once (the core
// bake's conservative UV raster: GL's own raster would drop thin triangles and border texels).
// Output, added by blending: sum over the batch of (w vis l, w vis), w = max(0, n.l) (cosine)
// or 1 (uniform) for lights above the shading horizon.
#define MAX_BATCH 8

uniform sampler2D position_tex;   // xyz: recentred surface point
uniform sampler2D normal_tex;     // xyz: unit shading normal (zero for padding fragments)
uniform sampler2D geo_tex;        // xyz: unit geometric normal, on the shading normal's side
uniform sampler2D shadow_maps[MAX_BATCH];  // depth of the first surface towards each light

uniform vec3 light_t[MAX_BATCH];  // shadow map axes: x, y
uniform vec3 light_b[MAX_BATCH];
uniform vec3 light_l[MAX_BATCH];  // unit direction towards the light
uniform int batch;                // lights in this batch, <= MAX_BATCH
uniform float inv_radius;
uniform float offset_texels;      // normal offset in shadow-map texels, times sin(theta)
uniform float texel_world;        // one shadow-map texel in world units
uniform float depth_bias;         // constant, window-depth units: depth quantization + rounding
uniform float slope_bias;         // window-depth units per unit of tan(theta): vertex snapping
uniform int pcf;                  // kernel radius in shadow-map texels (0: one tap)
uniform bool uniform_weighting;

out vec4 accum;

float visibility(int k, vec3 p, vec3 g) {
    vec3 l = light_l[k];
    // Normal offset (Holbein 2011): lift along the geometric normal by the shadow map's lateral
    // error (the farthest tap) times sin(theta). For a plane that puts the point in front of
    // its own surface at every tap, at any angle, and the lift stays bounded at grazing light,
    // unlike a pure tan(theta) depth bias.
    float cos_g = abs(dot(g, l));
    float sin_g = sqrt(max(0.0, 1.0 - cos_g * cos_g));
    vec3 q = p + g * (offset_texels * texel_world * sin_g);
    float tan_g = min(sin_g / max(cos_g, 1e-6), 8.0);
    float depth = 0.5 - 0.5 * dot(q, l) * inv_radius - depth_bias - slope_bias * tan_g;
    ivec2 size = textureSize(shadow_maps[k], 0);
    vec2 st = (vec2(dot(q, light_t[k]), dot(q, light_b[k])) * inv_radius * 0.5 + 0.5) * vec2(size);
    ivec2 c = ivec2(floor(st));
    float lit = 0.0;
    for (int dy = -pcf; dy <= pcf; ++dy) {
        for (int dx = -pcf; dx <= pcf; ++dx) {
            ivec2 tap = clamp(c + ivec2(dx, dy), ivec2(0), size - 1);
            lit += (depth <= texelFetch(shadow_maps[k], tap, 0).r) ? 1.0 : 0.0;
        }
    }
    return lit / float((2 * pcf + 1) * (2 * pcf + 1));
}

void main() {
    ivec2 ij = ivec2(gl_FragCoord.xy);
    vec3 n = texelFetch(normal_tex, ij, 0).xyz;
    vec3 p = texelFetch(position_tex, ij, 0).xyz;
    vec3 g = texelFetch(geo_tex, ij, 0).xyz;
    vec4 sum = vec4(0.0);
    for (int k = 0; k < batch; ++k) {
        float cos_n = dot(n, light_l[k]);
        if (cos_n > 0.0) {  // below the shading horizon: weight 0, skip the lookups
            float w = uniform_weighting ? 1.0 : cos_n;
            sum += vec4(light_l[k], 1.0) * (w * visibility(k, p, g));
        }
    }
    if (sum.w <= 0.0) {
        discard;  // nothing to add: save the blend
    }
    accum = sum;
}
