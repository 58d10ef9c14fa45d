<?xml version="1.0" encoding="UTF-8" ?>
<case app="dsph-post">
    <casedef />
    <execution>
        <parameters>
            <parameter key="Kernel" value="2" />
            <parameter key="ViscoTreatment" value="1" />
            <parameter key="Visco" value="0.05" />
            <parameter key="ViscoBoundFactor" value="0" />
            <parameter key="TimeOut" value="0.01" />
        </parameters>
        <particles np="5856" nb="704" nbf="0">
            <_summary>
                <positions>
                    <posmin x="-0.5" y="0" z="-0.05" />
                    <posmax x="0.5" y="0" z="0.56" />
                </positions>
                <moving count="704" />
                <fluid count="5152" />
            </_summary>
            <moving mk="10" begin="0" count="704" mkbound="0" />
            <fluid mk="1" begin="704" count="5152" mkfluid="0" />
        </particles>
        <constants>
            <data2d value="true" />
            <data2dposy value="0" />
            <gravity x="0" y="0" z="-9.81" />
            <gamma value="7" />
            <rhop0 value="1000" />
            <dp value="0.004" />
            <h value="0.005200006700303375" />
            <b value="110993.14285714286" />
            <massbound value="0.016" />
            <massfluid value="0.016" />
        </constants>
    </execution>
</case>
