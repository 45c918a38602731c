<?xml version="1.0" encoding="utf-8"?>
<!-- A textured box (Mitsuba's `cube` mesh, 1.2 units wide, centre at depth 5, turned
     to show three faces) floating in front of a textured wall at depth 10 that fills
     the view, lit by a constant sky through the direct integrator (smooth shading,
     soft occlusion only, no hard shadows). The box's silhouette blurs over the wall
     and its creases separate differently textured faces: occlusion edges and
     crease edges of a triangle mesh. -->
<scene version="3.0.0">
    <default name="width" value="256"/>
    <default name="height" value="192"/>
    <default name="spp" value="64"/>
    <integrator type="direct"/>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world">
            <lookat origin="0, 0, 0" target="0, 0, 1" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/>
            <integer name="height" value="$height"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <shape type="cube">
        <transform name="to_world">
            <scale value="0.6"/>
            <rotate y="1" angle="35"/>
            <rotate x="1" angle="-25"/>
            <translate x="-0.3" y="0.1" z="5"/>
        </transform>
        <bsdf type="diffuse">
            <texture type="bitmap" name="reflectance">
                <string name="filename" value="textures/noise_b.png"/>
                <transform name="to_uv"><scale value="1"/></transform>
            </texture>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <!-- wall, z = 10, 16 x 16 units: its borders are outside the view -->
        <transform name="to_world">
            <scale value="8"/>
            <translate z="10"/>
        </transform>
        <bsdf type="twosided">
            <bsdf type="diffuse">
                <texture type="bitmap" name="reflectance">
                    <string name="filename" value="textures/noise_a.png"/>
                    <transform name="to_uv"><scale value="3"/></transform>
                </texture>
            </bsdf>
        </bsdf>
    </shape>
    <emitter type="constant">
        <rgb name="radiance" value="1, 1, 1"/>
    </emitter>
</scene>
