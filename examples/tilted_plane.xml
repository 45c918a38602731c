<?xml version="1.0" encoding="utf-8"?>
<!-- A textured plane tilted 50 degrees away from the camera, depth 1.4 to 10.6,
     lit by a directional light along the view axis (no shadows, no shading noise).
     Texture-only: all lens information is in the interior blur. -->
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
            <scale value="6"/>
            <rotate x="1" angle="50"/>
            <translate z="6"/>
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
    <emitter type="directional">
        <vector name="direction" value="0, 0, 1"/>
        <rgb name="irradiance" value="3.14159, 3.14159, 3.14159"/>
    </emitter>
</scene>
