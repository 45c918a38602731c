<?xml version="1.0" encoding="utf-8"?>
<!-- One fronto-parallel textured plane at depth 5: only
     tan(defocus_angle/2) * |1 - focus_dist/5| is identifiable from it. -->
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
    <shape type="rectangle">
        <transform name="to_world">
            <scale value="4"/>
            <translate z="5"/>
        </transform>
        <bsdf type="twosided">
            <bsdf type="diffuse">
                <texture type="bitmap" name="reflectance">
                    <string name="filename" value="textures/noise_a.png"/>
                    <transform name="to_uv"><scale value="2"/></transform>
                </texture>
            </bsdf>
        </bsdf>
    </shape>
    <emitter type="directional">
        <vector name="direction" value="0, 0, 1"/>
        <rgb name="irradiance" value="3.14159, 3.14159, 3.14159"/>
    </emitter>
</scene>
