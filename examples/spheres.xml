<?xml version="1.0" encoding="utf-8"?>
<!-- Spheres at depths 4, 6.5 and 10 in front of a textured ground and back wall,
     lit by a constant sky through the direct integrator (smooth shading, no hard
     shadows). The spheres' silhouettes blur over what lies behind them:
     occlusion edges carry much of the defocus signal. -->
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
    <shape type="sphere">
        <point name="center" x="-1.0" y="-0.5" z="4.0"/>
        <float name="radius" value="0.5"/>
        <bsdf type="diffuse">
                <texture type="bitmap" name="reflectance">
                    <string name="filename" value="textures/noise_b.png"/>
                    <transform name="to_uv"><scale value="2"/></transform>
                </texture>
        </bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="0.5" y="-0.1" z="6.5"/>
        <float name="radius" value="0.7"/>
        <bsdf type="diffuse">
                <texture type="bitmap" name="reflectance">
                    <string name="filename" value="textures/noise_c.png"/>
                    <transform name="to_uv"><scale value="2"/></transform>
                </texture>
        </bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="2.3" y="0.6" z="10.0"/>
        <float name="radius" value="0.9"/>
        <bsdf type="diffuse">
                <texture type="bitmap" name="reflectance">
                    <string name="filename" value="textures/noise_b.png"/>
                    <transform name="to_uv"><scale value="2"/></transform>
                </texture>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <!-- ground, y = -1.3 -->
        <transform name="to_world">
            <scale value="10"/>
            <rotate x="1" angle="-90"/>
            <translate y="-1.3" z="8"/>
        </transform>
        <bsdf type="twosided">
            <bsdf type="diffuse">
                <texture type="bitmap" name="reflectance">
                    <string name="filename" value="textures/noise_a.png"/>
                    <transform name="to_uv"><scale value="4"/></transform>
                </texture>
            </bsdf>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <!-- back wall, z = 14 -->
        <transform name="to_world">
            <scale value="10"/>
            <translate z="14"/>
        </transform>
        <bsdf type="twosided">
            <bsdf type="diffuse">
                <texture type="bitmap" name="reflectance">
                    <string name="filename" value="textures/noise_c.png"/>
                    <transform name="to_uv"><scale value="3"/></transform>
                </texture>
            </bsdf>
        </bsdf>
    </shape>
    <emitter type="constant">
        <rgb name="radiance" value="1, 1, 1"/>
    </emitter>
</scene>
